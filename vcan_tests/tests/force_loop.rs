//! The squeeze loop (eq. 10 PID, eq. 11 internal admittance) in closed loop against the emulated
//! robot (finite contact stiffness, servo compliance, F/T noise): step responses up to
//! `contact.f_max` settle without sustained oscillation and with a bounded overshoot, the measured
//! squeeze never exceeds f_max by more than 5 %, and the heavy stacked case at the friction limit
//! holds (issue 14, item 4; docs/controller.md, "The squeeze loop up to f_max").

use std::path::Path;

use clampd::config::{Config, LiveGains};
use clampd::rt::Command;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim::{SimOptions, Simulation};

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn config() -> Config {
    vcan_tests::sim::shipped_config().expect("shipped configuration is valid")
}

fn scenario(name: &str) -> Scenario {
    Scenario::from_file(Path::new(REPO).join(format!("config/scenarios/{name}.toml")))
        .expect("shipped scenario is valid")
}

/// One step of the constant squeeze target, as the controller measured it and as the emulator's
/// pads felt it.
struct Step {
    from: f64,
    to: f64,
    measured: Vec<f64>,
    /// Larger of the two pads' true normal forces, every cycle.
    true_max: Vec<f64>,
}

impl Step {
    fn peak(&self) -> f64 {
        self.measured.iter().copied().fold(f64::MIN, f64::max)
    }
    /// Peak-to-peak and mean of the measured squeeze over the last second.
    fn last_second(&self) -> (f64, f64) {
        let tail = &self.measured[self.measured.len() - 1000..];
        let (lo, hi) = tail
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        (hi - lo, tail.iter().sum::<f64>() / tail.len() as f64)
    }
}

/// Clamps a box of `mass` (true μ `mu`) with the constant squeeze `pre`, lifts it, then steps the
/// constant target through `levels`, 2.5 s each (live gain reloads, as SIGHUP does).
fn step_responses(mass: f64, mu: f64, pre: f64, levels: &[f64]) -> (Vec<Step>, f64) {
    let mut s = scenario("squeeze_steps");
    s.object.mass = mass;
    s.object.mu = mu;
    s.controller.constant_squeeze = pre;
    let mut sim = Simulation::new(&config(), &s).expect("simulation starts up");
    // Settled before the first step: the table goes at 1.5 s, the weight is tared at 2.5 s and
    // eq. (8) brings the box back to its pose with B_a,z / K_a,z = 0.75 s (without a weight
    // latched at the clamp, the box sagged m g / K_a,z = 1 cm meanwhile).
    sim.run_cycles(5000).expect("runs");
    assert_eq!(sim.engine().output().phase, control::Phase::Clamped);
    let f_max = sim.engine().controller().config().contact.f_max;
    let slip0 = sim.emulator().truth().slip_distance;
    let mut gains = LiveGains::of(sim.engine().controller().config());
    let mut steps = Vec::new();
    let mut from = pre;
    for &to in levels {
        gains.constant_force = to;
        sim.engine_mut()
            .apply_command(&Command::ReloadGains(gains))
            .expect("live gains accepted");
        let mut measured = Vec::with_capacity(2500);
        let mut true_max = Vec::with_capacity(2500);
        sim.run_cycles_with(2500, |sim| {
            measured.push(sim.engine().output().diag.squeeze_force);
            let n = sim.emulator().truth().normal_force;
            true_max.push(n[0].max(n[1]));
        })
        .expect("runs");
        steps.push(Step {
            from,
            to,
            measured,
            true_max,
        });
        from = to;
    }
    let slip1 = sim.emulator().truth().slip_distance;
    let slip = [slip1[0] - slip0[0], slip1[1] - slip0[1]];
    assert_eq!(
        sim.engine().output().phase,
        control::Phase::Clamped,
        "{mass} kg: still clamped"
    );
    for st in &steps {
        let min = st.measured.iter().copied().fold(f64::MAX, f64::min);
        println!(
            "{mass} kg, {:.0} → {:.0} N: min {min:.2} N, peak {:.2} N",
            st.from,
            st.to,
            st.peak()
        );
    }
    // The lifted box stayed on the pads during the steps (μ 0.6 holds it at every level; the
    // emulator's point contacts creep a little on each large force change).
    assert!(
        slip[0].max(slip[1]) < 3e-3,
        "{mass} kg: slip {:.2} mm",
        slip[0].max(slip[1]) * 1e3
    );
    (steps, f_max)
}

#[test]
fn squeeze_steps_to_20_50_and_80_n_settle_without_oscillation_and_never_exceed_f_max_by_5_percent()
{
    // A light and a heavy box (true μ 0.6: nothing slips; the loop alone is tested), steps up to
    // f_max and the full-range steps down and up again.
    for (mass, pre) in [(0.4, 12.0), (1.5, 30.0)] {
        let (steps, f_max) = step_responses(mass, 0.6, pre, &[20.0, 50.0, 80.0, 20.0, 80.0]);
        for st in &steps {
            let (pp, mean) = st.last_second();
            let peak = st.peak();
            let true_peak = st.true_max.iter().copied().fold(f64::MIN, f64::max);
            println!(
                "{mass} kg, {:.0} → {:.0} N: peak {peak:.2} N (true {true_peak:.2}), \
                 last second p-p {pp:.2} N, mean {mean:.2} N",
                st.from, st.to
            );
            // Settled, no sustained oscillation.
            assert!(
                pp < 2.0,
                "{mass} kg, step to {} N: last-second peak-to-peak {pp:.2} N",
                st.to
            );
            assert!(
                (mean - st.to).abs() < 1.0,
                "{mass} kg, step to {} N: mean {mean:.2} N",
                st.to
            );
            // Overshoot bounded: 10 % of the step below f_max, nothing beyond f_max + 5 %.
            if st.to > st.from {
                assert!(
                    peak - st.to <= 0.1 * st.to,
                    "{mass} kg, step {} → {} N: peak {peak:.2} N",
                    st.from,
                    st.to
                );
            }
            assert!(
                peak <= 1.05 * f_max && true_peak <= 1.05 * f_max,
                "{mass} kg, step to {} N: measured peak {peak:.2} N, true {true_peak:.2} N, f_max {f_max}",
                st.to
            );
        }
        // At f_max itself the ceiling leaves no room for an overshoot of the PID.
        let at_fmax = steps.iter().filter(|s| s.to == f_max);
        for st in at_fmax {
            assert!(
                st.peak() <= 1.02 * f_max,
                "{mass} kg, step {} → f_max: peak {:.2} N",
                st.from,
                st.peak()
            );
        }
    }
}

#[test]
fn a_box_stacked_to_4_kg_on_mu_0_3_is_held_at_f_max_with_the_squeeze_inside_f_max_plus_5_percent() {
    let s = scenario("heavy_stacked");
    let mut sim = Simulation::new(&config(), &s).expect("simulation starts up");
    let f_max = sim.engine().controller().config().contact.f_max;
    let r = sim.run(&SimOptions::default()).expect("simulation runs");
    println!("{}", r.summary());
    assert!(r.held, "the 4.0 kg box is held");
    assert!(r.max_slip_m < 0.005, "slip {:.2} mm", r.max_slip_m * 1e3);
    assert!(
        r.internal_force_max_n <= 1.05 * f_max,
        "measured squeeze peaked at {:.2} N (f_max {f_max} N)",
        r.internal_force_max_n
    );
    // 4.0 kg at μ 0.3 needs m g / (2 μ) = 65 N: the squeeze ends near f_max.
    assert!(
        r.internal_force_final_n > 65.4 && r.internal_force_final_n <= 1.05 * f_max,
        "final squeeze {:.2} N",
        r.internal_force_final_n
    );
}
