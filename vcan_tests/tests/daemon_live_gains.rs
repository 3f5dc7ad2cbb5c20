//! Live gain reload (SIGHUP) in closed loop: the engine receives new live gains through its
//! command path while the box is clamped, the controller uses them from the next cycle (observable:
//! a larger squeeze margin raises the measured internal force), the joint targets do not jump and
//! the box stays clamped. Invalid gains are refused by key and change nothing.

use clampd::config::{Config, LiveGains};
use clampd::engine::Pump;
use clampd::rt::{Command, CommandError, EngineState};
use vcan_tests::scenario::{Scenario, clamped_timeline_toml};
use vcan_tests::sim::{SimOptions, Simulation, shipped_config};

/// Clamp a 400 g box and lift it off its support; the scenario ends clamped at 8 s, after the
/// slip guard's floor from the lift has decayed onto eq. (9)'s target.
fn clamped() -> (Config, Simulation) {
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_toml(&clamped_timeline_toml("live_gains", 8.0, ""), "live_gains")
        .expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    let r = sim.run(&SimOptions::default()).expect("run");
    assert_eq!(r.final_state, "clamped", "{}", r.summary());
    (cfg, sim)
}

/// `n` more cycles of the daemon's cyclic path; returns the largest per-cycle change of any joint
/// target and the last measured squeeze (N).
fn cycles(sim: &mut Simulation, n: usize) -> (f64, f64) {
    let period = std::time::Duration::from_millis(1);
    let mut max_step: f64 = 0.0;
    let mut prev = *sim.engine().held_targets();
    for _ in 0..n {
        let engine = sim.engine_mut();
        let now = engine.pump_mut().now() + period;
        engine.pump_mut().advance_to(now);
        engine.run_cycle(now, now + period);
        assert_eq!(engine.state(), EngineState::Clamped, "{:?}", engine.fault());
        let q = *engine.held_targets();
        max_step = max_step.max((q - prev).abs().max());
        prev = q;
    }
    (max_step, sim.engine().output().diag.squeeze_force)
}

#[test]
fn a_live_reload_during_a_clamp_changes_the_squeeze_without_a_target_jump() {
    let (cfg, mut sim) = clamped();
    let (step_before, squeeze_before) = cycles(&mut sim, 500);
    let target_before = sim.engine().output().diag.squeeze_target;
    let mut g = LiveGains::of(&cfg.controller);
    g.optimal_margin += 6.0;
    g.force_kp *= 1.5;
    g.object_damping[5] *= 1.2;
    sim.engine_mut()
        .apply_command(&Command::ReloadGains(g))
        .expect("valid live gains are applied");
    let c = sim.engine().controller().config();
    assert_eq!(c.internal_force.optimal_margin, g.optimal_margin);
    assert_eq!(c.internal_force.kp, g.force_kp);
    assert_eq!(c.object_admittance.damping[5], g.object_damping[5]);
    // The first cycles after the reload: no jump.
    let (step_right_after, _) = cycles(&mut sim, 20);
    let (step_after, squeeze_after) = cycles(&mut sim, 1500);
    let target_after = sim.engine().output().diag.squeeze_target;
    let tr = sim.emulator().truth();
    println!(
        "squeeze {squeeze_before:.2} N (target {target_before:.2}) -> {squeeze_after:.2} N (target {target_after:.2}); \
         largest target step per cycle: before {step_before:.2e}, right after {step_right_after:.2e}, later {step_after:.2e} rad; \
         true normal forces {:.1?} N",
        tr.normal_force
    );
    assert!(
        target_after > target_before + 4.0,
        "the margin raised the squeeze target: {target_before:.2} -> {target_after:.2} N"
    );
    assert!(
        squeeze_after > squeeze_before + 3.0,
        "the measured squeeze followed: {squeeze_before:.2} -> {squeeze_after:.2} N"
    );
    // Normal motion while clamped is ~2e-5 rad per cycle; a jump (a state reset) would be the
    // velocity bound's 1e-3 rad per cycle or more.
    assert!(
        step_right_after < 2e-4,
        "no target jump: {step_right_after:.2e} rad per cycle after the reload vs {step_before:.2e} before"
    );
    assert!(
        tr.normal_force[0] > 10.0 && tr.normal_force[1] > 10.0,
        "both pads press: {:.1?} N",
        tr.normal_force
    );
    assert!(
        tr.slip_distance[0] < 2e-3,
        "box held: slip {:.2} mm",
        tr.slip_distance[0] * 1e3
    );
}

#[test]
fn an_invalid_live_gain_is_refused_by_key_and_changes_nothing() {
    let (cfg, mut sim) = clamped();
    let before = LiveGains::of(sim.engine().controller().config());
    let mut g = LiveGains::of(&cfg.controller);
    g.force_kp = 2.0;
    g.internal_damping[3] = -1.0;
    assert_eq!(
        sim.engine_mut().apply_command(&Command::ReloadGains(g)),
        Err(CommandError::InvalidGain {
            key: "internal_admittance.damping"
        })
    );
    assert_eq!(
        LiveGains::of(sim.engine().controller().config()),
        before,
        "no gain changed, not even the valid kp"
    );
    let _ = cycles(&mut sim, 100);
}
