//! HIL, issue 21: the real `clampd` is killed (SIGKILL, then SIGTERM) while it clamps a hanging
//! box on vcan and restarted on the same buses, as systemd's `Restart=` does; the restarted
//! daemon adopts the holding drives and the clamp. Asserted from `clampd-emu`'s truth file: the
//! box stays in the grip (slip ≤ 1.5 mm from the kill, pads pressing), neither pad force ever
//! falls below 80 % of its value at the kill (`watch`, every physics cycle from 1.1 s on), no joint
//! target steps by more than 0.2 mrad in a cycle, and no holding drive ever applied a controlword
//! that drops torque. The daemon reports `clamped` again, without a fault.
//!
//! See `hil_support/daemon.rs` for the rig. Run with `scripts/hil.sh`.

mod hil_support;

use std::path::Path;
use std::time::{Duration, Instant};

use hil_support::daemon::{CLAMP_DEADLINE, REPO, Rig, RigOptions, STARTUP_DEADLINE};

/// Largest slip from the kill to the end of the check (m).
const MAX_SLIP_M: f64 = 1.5e-3;
/// Largest joint target step of one cycle (rad); see `restart_adopt.rs`.
const MAX_TARGET_STEP: f64 = 2e-4;

fn num(v: &serde_json::Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"))
}

#[test]
fn clampd_killed_and_restarted_while_clamped_on_vcan_keeps_the_box() {
    let t0 = Instant::now();
    let scenario = Path::new(REPO).join("vcan_tests/hil/scenarios/restart.toml");
    let mut rig = Rig::start(
        "restart",
        &RigOptions {
            scenario: Some(scenario),
            emu_args: vec!["--watch-from".into(), "1.1".into()],
            ..RigOptions::default()
        },
    );
    rig.start_timeline();
    rig.wait_state("clamped", CLAMP_DEADLINE);
    // The clamp is reached at ~1.1 s of the timeline (the table went at 0.95 s): the first kill
    // 0.05 s later, with the pad forces watched from 1.1 s.
    let mut t_kill = 1.15;
    for sig in ["-KILL", "-TERM"] {
        let at_kill = rig.wait_timeline(t_kill, Duration::from_secs(240));
        Rig::assert_pads_press(&at_kill, "before the kill");
        let f0 = [
            num(&at_kill["normal_force_n"][0], "normal force"),
            num(&at_kill["normal_force_n"][1], "normal force"),
        ];
        let status = rig.restart_daemon(sig);
        if sig == "-TERM" {
            assert!(status.success(), "clampd exited {status} on SIGTERM");
        }
        let s = rig.wait_state("clamped", STARTUP_DEADLINE);
        assert!(s["fault"].is_null(), "{sig}: restarted with a fault: {s}");
        let log = rig.daemon.log_text();
        assert!(
            log.contains("adopted a clamped object"),
            "{sig}: the restarted daemon did not adopt the clamp; its log:\n{log}"
        );
        // 0.06 s of simulated time (3 s of wall time) in the restarted daemon's clamp.
        let t_now = num(&rig.truth_now()["timeline_s"], "timeline");
        let after = rig.wait_timeline(t_now + 0.06, Duration::from_secs(120));
        eprintln!("{sig}: truth after the restart: {after}");
        Rig::assert_pads_press(&after, "after the restart");
        let slip = Rig::slip_since(&after, &at_kill);
        let w = &after["watch"];
        let min = [
            num(&w["min_normal_force_n"][0], "watch.min_normal_force_n"),
            num(&w["min_normal_force_n"][1], "watch.min_normal_force_n"),
        ];
        let step = num(&w["max_target_step_rad"], "watch.max_target_step_rad");
        eprintln!(
            "{sig}: pad forces at the kill {:.2}/{:.2} N, min since 1.1 s {:.2}/{:.2} N, now {}; slip {:.3} mm; max target step {step:.2e} rad (joint {})",
            f0[0],
            f0[1],
            min[0],
            min[1],
            after["normal_force_n"],
            slip * 1e3,
            w["max_target_step_joint"]
        );
        assert!(slip <= MAX_SLIP_M, "{sig}: slip {:.3} mm", slip * 1e3);
        for i in 0..2 {
            assert!(
                min[i] >= 0.8 * f0[i],
                "{sig}: pad {i} force fell to {:.2} N (was {:.2} N at the kill)",
                min[i],
                f0[i]
            );
        }
        assert!(step <= MAX_TARGET_STEP, "{sig}: target step {step:.2e} rad");
        assert_eq!(
            after["holding_torque_off_commands"], 0,
            "{sig}: a holding drive was sent a torque-off controlword: {after}"
        );
        if sig == "-TERM" {
            assert!(
                num(&after["holding_quick_stops"], "quick stops") > 0.0,
                "the safe stop quick-stops the drives: {after}"
            );
        }
        t_kill = num(&after["timeline_s"], "timeline") + 0.05;
    }
    let truth = rig.stop();
    assert_eq!(truth["holding_torque_off_commands"], 0, "{truth}");
    eprintln!("test time: {:.1} s", t0.elapsed().as_secs_f64());
}
