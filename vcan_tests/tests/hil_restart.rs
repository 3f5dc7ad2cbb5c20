//! HIL, issue 21: the real `clampd` dies while it clamps a hanging box on vcan and a new one
//! starts on the same buses, as systemd's `Restart=` does; the restarted daemon adopts the holding
//! drives and the clamp. Five deaths in one rig, one after the other: SIGKILL, SIGTERM (safe stop,
//! exit 0), the watchdog's kill (systemd's `WatchdogSec=` sends SIGABRT, `WatchdogSignal=`'s
//! default: the process aborts wherever it is, mid-cycle), and a power cut of the PC (the process
//! gone at once, 2 s before the PC is back, `/run` lost — the ctl socket file removed), once with
//! the state directory's `ft_bias.json` kept and once with it lost (the drives keep their last
//! targets meanwhile). Asserted from `clampd-emu`'s truth file after each: the box stays in the
//! grip (slip ≤ 1.5 mm from the kill, pads pressing), neither pad force ever falls below 80 % of
//! its value at the kill (`watch`, every physics cycle from 1.1 s on), no joint target steps by
//! more than 0.2 mrad in a cycle, and no holding drive ever applied a controlword that drops
//! torque. The restarted daemon logs the adoption and reports `clamped` again, without a fault.
//!
//! A sixth death (issue 15 item 4, losing the PC): SIGKILL, and the new daemon starts only after
//! every drive reacted to the lost master heartbeat on its own. Asserted on each of the 14 drives
//! (the emulator's truth, wall-clock stamps): its heartbeat consumer (0x1016) timed out no earlier
//! than the consumer time less one heartbeat period after the kill and no later than 1 s past the
//! consumer time, it is in Quick stop active (0x6007 = 3, 0x605A = 6), and the restarted daemon
//! brings it back to Operation enabled with the same bounds as above (no torque-off controlword,
//! no target step, the box in the grip).
//!
//! See `hil_support/daemon.rs` for the rig. Run with `scripts/hil.sh`.

mod hil_support;

use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::time::{Duration, Instant};

use hil_support::daemon::{
    CLAMP_DEADLINE, DRIVE_CONSUMER_WALL_MS, HEARTBEAT_PRODUCER_WALL_MS, REPO, Rig, RigOptions,
    STARTUP_DEADLINE,
};

/// Largest slip from the kill to the end of the check (m).
const MAX_SLIP_M: f64 = 1.5e-3;
/// Largest joint target step of one cycle (rad); see `restart_adopt.rs`.
const MAX_TARGET_STEP: f64 = 2e-4;

/// One way the daemon dies, and what the restart finds.
struct Mode {
    name: &'static str,
    /// kill(1)'s signal argument.
    signal: &'static str,
    /// Wall time with no daemon.
    gap: Duration,
    /// `/run` lost: the ctl socket file removed before the new start.
    power_cut: bool,
    /// The state directory's `ft_bias.json` lost.
    lose_ft_bias: bool,
    /// The new daemon starts only after every drive reacted to the lost master heartbeat.
    past_consumer: bool,
}

/// In this order in one rig (the lost bias last: an adopting start-up does not tare, so no
/// bias is saved again).
const MODES: [Mode; 6] = [
    Mode {
        name: "SIGKILL",
        signal: "-KILL",
        gap: Duration::ZERO,
        power_cut: false,
        lose_ft_bias: false,
        past_consumer: false,
    },
    Mode {
        name: "SIGKILL, back after the drives' consumer time",
        signal: "-KILL",
        gap: Duration::ZERO,
        power_cut: false,
        lose_ft_bias: false,
        past_consumer: true,
    },
    Mode {
        name: "SIGTERM",
        signal: "-TERM",
        gap: Duration::ZERO,
        power_cut: false,
        lose_ft_bias: false,
        past_consumer: false,
    },
    Mode {
        name: "watchdog (SIGABRT)",
        signal: "-ABRT",
        gap: Duration::ZERO,
        power_cut: false,
        lose_ft_bias: false,
        past_consumer: false,
    },
    Mode {
        name: "power cut",
        signal: "-KILL",
        gap: Duration::from_secs(2),
        power_cut: true,
        lose_ft_bias: false,
        past_consumer: false,
    },
    Mode {
        name: "power cut, ft_bias.json lost",
        signal: "-KILL",
        gap: Duration::from_secs(2),
        power_cut: true,
        lose_ft_bias: true,
        past_consumer: false,
    },
];

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock after 1970")
        .as_secs_f64()
}

/// Waits (in the gap) until every drive's heartbeat consumer timed out after `killed_at` (Unix
/// seconds), and checks each reaction: on time, and the drive in Quick stop active.
fn wait_for_the_drives_reaction(truth_file: &Path, killed_at: f64) {
    let consumer = DRIVE_CONSUMER_WALL_MS as f64 / 1e3;
    let producer = HEARTBEAT_PRODUCER_WALL_MS as f64 / 1e3;
    let t0 = Instant::now();
    let bound = Duration::from_secs_f64(consumer + 20.0);
    loop {
        let truth: serde_json::Value = std::fs::read_to_string(truth_file)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or(serde_json::Value::Null);
        let drives = truth["drives"].as_array().cloned().unwrap_or_default();
        let reacted: Vec<f64> = drives
            .iter()
            .filter_map(|d| d["last_heartbeat_loss_unix_s"].as_f64())
            .filter(|&t| t > killed_at)
            .collect();
        if drives.len() == 14 && reacted.len() == 14 {
            for (j, d) in drives.iter().enumerate() {
                let dt = num(&d["last_heartbeat_loss_unix_s"], "loss time") - killed_at;
                eprintln!(
                    "drive {j}: consumer timed out {dt:.2} s after the kill, now {}",
                    d["state"]
                );
                assert!(
                    dt >= consumer - producer - 0.1 && dt <= consumer + 1.0,
                    "drive {j}: its consumer timed out {dt:.2} s after the kill (consumer {consumer} s, master heartbeat every {producer} s): {d}"
                );
                assert_eq!(
                    d["state"], "QuickStopActive",
                    "drive {j}: not holding in Quick stop active after losing the master: {d}"
                );
            }
            return;
        }
        assert!(
            t0.elapsed() < bound,
            "{} of 14 drives reacted to the lost master heartbeat within {bound:?} of the kill: {}",
            reacted.len(),
            truth["drives"]
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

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
    for mode in MODES {
        let what = mode.name;
        let t_mode = Instant::now();
        let at_kill = rig.wait_timeline(t_kill, Duration::from_secs(240));
        Rig::assert_pads_press(&at_kill, "before the kill");
        let f0 = [
            num(&at_kill["normal_force_n"][0], "normal force"),
            num(&at_kill["normal_force_n"][1], "normal force"),
        ];
        let log_before = rig.daemon.log_text().len();
        let killed_at = unix_now();
        let status = rig.restart_daemon_after(mode.signal, mode.gap, |dir| {
            if mode.past_consumer {
                wait_for_the_drives_reaction(&dir.join("truth.json"), killed_at);
            }
            if mode.power_cut {
                // /run is gone after a power cut: no stale socket file.
                let _ = std::fs::remove_file(dir.join("ctl.sock"));
            }
            if mode.lose_ft_bias {
                std::fs::remove_file(dir.join("ft_bias.json"))
                    .expect("ft_bias.json was written by the tare of the first start-up");
            }
        });
        match mode.signal {
            "-TERM" => assert!(status.success(), "clampd exited {status} on SIGTERM"),
            "-ABRT" => assert_eq!(
                status.signal(),
                Some(6),
                "{what}: clampd did not die of SIGABRT: {status}"
            ),
            _ => assert_eq!(status.signal(), Some(9), "{what}: {status}"),
        }
        let s = rig.wait_state("clamped", STARTUP_DEADLINE);
        assert!(s["fault"].is_null(), "{what}: restarted with a fault: {s}");
        let log = rig.daemon.log_text();
        let new_log = log.get(log_before..).unwrap_or_default();
        assert!(
            new_log.contains("adopted a clamped object"),
            "{what}: the restarted daemon did not adopt the clamp; its log:\n{new_log}"
        );
        assert_eq!(
            new_log.contains("F/T bias unknown"),
            mode.lose_ft_bias,
            "{what}: the adopted squeeze is the floor exactly when the saved bias is lost; its log:\n{new_log}"
        );
        // 0.06 s of simulated time (3 s of wall time) in the restarted daemon's clamp.
        let t_now = num(&rig.truth_now()["timeline_s"], "timeline");
        let after = rig.wait_timeline(t_now + 0.06, Duration::from_secs(120));
        eprintln!("{what}: truth after the restart: {after}");
        Rig::assert_pads_press(&after, "after the restart");
        let slip = Rig::slip_since(&after, &at_kill);
        let w = &after["watch"];
        let min = [
            num(&w["min_normal_force_n"][0], "watch.min_normal_force_n"),
            num(&w["min_normal_force_n"][1], "watch.min_normal_force_n"),
        ];
        let step = num(&w["max_target_step_rad"], "watch.max_target_step_rad");
        eprintln!(
            "{what}: pad forces at the kill {:.2}/{:.2} N, min since 1.1 s {:.2}/{:.2} N, now {}; slip {:.3} mm; max target step {step:.2e} rad (joint {}); {:.1} s of wall time",
            f0[0],
            f0[1],
            min[0],
            min[1],
            after["normal_force_n"],
            slip * 1e3,
            w["max_target_step_joint"],
            t_mode.elapsed().as_secs_f64()
        );
        assert!(slip <= MAX_SLIP_M, "{what}: slip {:.3} mm", slip * 1e3);
        for i in 0..2 {
            // The watch's minimum runs from 1.1 s: it covers every earlier restart too, against
            // this kill's forces (each restart kept them within a few per cent).
            assert!(
                min[i] >= 0.8 * f0[i],
                "{what}: pad {i} force fell to {:.2} N (was {:.2} N at the kill)",
                min[i],
                f0[i]
            );
        }
        assert!(
            step <= MAX_TARGET_STEP,
            "{what}: target step {step:.2e} rad"
        );
        assert_eq!(
            after["holding_torque_off_commands"], 0,
            "{what}: a holding drive was sent a torque-off controlword: {after}"
        );
        if mode.past_consumer {
            for (j, d) in after["drives"].as_array().into_iter().flatten().enumerate() {
                assert_eq!(
                    d["state"], "OperationEnabled",
                    "{what}: drive {j} not back in Operation enabled after the adoption: {d}"
                );
            }
        }
        if mode.signal == "-TERM" {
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
