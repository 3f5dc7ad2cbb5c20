//! HIL: the paper's experiments with the real `clampd` binary and `clampd-emu` over vcan0..vcan7,
//! shortened to a few simulated seconds (`vcan_tests/hil/scenarios/`): stacked loads (Fig. 5b)
//! with the daemon's candump bus log replayed by can-utils afterwards, and a push on the box with
//! pulls on the arms (Fig. 7) while a third process floods a bus with malformed frames. Outcomes
//! come from `clampd-emu`'s ground truth, with the bounds of `paper_experiments.rs`.
//!
//! See `hil_support/daemon.rs` for the rig (pace 0.02, timeline alignment). Run with
//! `scripts/hil.sh`.

mod hil_support;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use hil_support::daemon::{CLAMP_DEADLINE, HELD_MAX_SLIP_M, REPO, Rig, RigOptions, wall_per_sim_s};
use hil_support::{key, open, parse_log_line, std_frame};
use socketcan::{CanErrorFrame, CanFrame, Socket, SocketOptions};

fn f64_of(v: &serde_json::Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"))
}

/// Upper bound for the emulator's timeline to reach `t` from now at the rig's pace (twice the
/// nominal).
fn timeline_bound(t: f64) -> Duration {
    Duration::from_secs_f64(2.0 * t * wall_per_sim_s() + 60.0)
}

/// One line of a candump log (`(sec.usec) iface ID#DATA`), strictly parsed
/// ([`parse_log_line`]) and limited to what the daemon logs in these scenarios: standard-id data
/// frames of up to 8 bytes (the emulator sends no extended ids, vcan no error frames; the daemon
/// would log both).
fn parse_candump(line: &str) -> Result<(u128, String, u16, Vec<u8>), String> {
    let l = parse_log_line(line)?;
    match l.frame {
        ('D', id, false, data) if data.len() <= 8 => {
            let id = u16::try_from(id).map_err(|_| format!("id: {line:?}"))?;
            Ok((l.micros, l.iface, id, data))
        }
        _ => Err(format!(
            "not a standard-id data frame of up to 8 bytes: {line:?}"
        )),
    }
}

/// The daemon's candump log: every line in the format, every bus present with its SYNC and the
/// cyclic PDOs; the frames of vcan3 replay onto vcan3 with `canplayer` identically and in order,
/// and `log2asc` converts them.
fn check_candump_log(path: &Path, dir: &Path) {
    let text = std::fs::read_to_string(path).expect("candump log written");
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines.len() > 1000, "candump log has {} lines", lines.len());
    let mut last = 0u128;
    let mut seen = std::collections::BTreeSet::new();
    let mut vcan3 = Vec::new();
    for l in &lines {
        let (t, iface, id, data) = parse_candump(l).unwrap_or_else(|e| panic!("candump log: {e}"));
        assert!(t >= last, "timestamps go backwards at {l:?}");
        last = t;
        assert!(
            iface.len() == 5 && iface.starts_with("vcan"),
            "interface {iface:?} is not one of vcan0..vcan7"
        );
        seen.insert((iface.clone(), id));
        if iface == "vcan3" && vcan3.len() < 300 {
            vcan3.push((*l, id, data));
        }
    }
    for n in 0..8 {
        let iface = format!("vcan{n}");
        assert!(
            seen.contains(&(iface.clone(), 0x080)),
            "no SYNC logged on {iface}"
        );
    }
    // left_j1 (node 1) on vcan0: RPDO1 0x201 out, TPDO1 0x181 in; left F/T (node 40) TPDOs.
    for (iface, id) in [
        ("vcan0", 0x201),
        ("vcan0", 0x181),
        ("vcan3", 0x1A8),
        ("vcan3", 0x2A8),
    ] {
        assert!(
            seen.contains(&(iface.to_string(), id)),
            "no frame {id:#05x} logged on {iface}"
        );
    }
    let replay = dir.join("replay.log");
    let replay_text: String = vcan3.iter().map(|(l, _, _)| format!("{l}\n")).collect();
    std::fs::write(&replay, replay_text).expect("write replay log");
    let rx = open("vcan3");
    // canplayer runs while this test reads: a socket's default receive buffer holds only ~280
    // frames, so a reader that falls behind loses the tail (the receiver drops silently). With
    // four HIL guests and a build on the two host CPUs this reader did fall behind (frame 290 of
    // 300 lost, 2026-12-25): the buffer is raised to hold the whole replay many times over
    // (SO_RCVBUFFORCE lifts the rmem_max cap; the harness runs as root, as the burst test needs).
    rx.set_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, 8 << 20)
        .expect("SO_RCVBUFFORCE (run as root through scripts/hil.sh)");
    let player = Command::new("canplayer")
        .args(["-v", "-t", "-g", "2", "-I"])
        .arg(&replay)
        .arg("vcan3=vcan3")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run canplayer");
    for (k, (l, id, data)) in vcan3.iter().enumerate() {
        let f = rx
            .read_frame_timeout(Duration::from_secs(20))
            .unwrap_or_else(|e| {
                panic!(
                    "replayed frame {k} of {} ({l:?}) not received on vcan3: {e}",
                    vcan3.len()
                )
            });
        let (kind, raw, ext, got) = key(&f);
        assert_eq!(
            (kind, raw, ext, got.as_slice()),
            ('D', u32::from(*id), false, data.as_slice()),
            "replayed frame {k} differs from the log line {l:?}"
        );
    }
    let out = player.wait_with_output().expect("wait for canplayer");
    assert!(
        out.status.success(),
        "canplayer -t -I {} vcan3=vcan3: {}; stderr: {}",
        replay.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let played = String::from_utf8_lossy(&out.stdout).lines().count();
    assert_eq!(played, vcan3.len(), "canplayer -v lists each frame it sent");
    let out = Command::new("log2asc")
        .arg("-I")
        .arg(&replay)
        .arg("vcan3")
        .output()
        .expect("run log2asc");
    assert!(out.status.success(), "log2asc: {}", out.status);
    let asc = String::from_utf8_lossy(&out.stdout);
    let rows = asc.lines().filter(|l| l.contains(" d ")).count();
    assert_eq!(rows, vcan3.len(), "log2asc data rows; output:\n{asc}");
}

#[test]
fn stacked_loads_on_vcan_the_optimized_squeeze_holds_the_box_and_the_bus_log_replays() {
    let t0 = Instant::now();
    let scenario = Path::new(REPO).join("vcan_tests/hil/scenarios/stacked_loads.toml");
    let mut rig = Rig::start(
        "stacked",
        &RigOptions {
            scenario: Some(scenario),
            candump: true,
            ..RigOptions::default()
        },
    );
    rig.start_timeline();
    rig.wait_state("clamped", CLAMP_DEADLINE);
    let at_clamp = rig.truth_now();
    let end = rig.wait_timeline(3.4, timeline_bound(3.4));
    let s = rig.status();
    assert_eq!(s["state"], "clamped", "still clamped at the end: {s}");
    assert_eq!(s["fault_count"], 0, "no fault: {s}");
    // 1.2 kg on two contacts with the controller's safety μ = 0.15: f_n ≥ m g / (2 μ) = 39.2 N.
    let bound = 1.2 * 9.81 / (2.0 * 0.15);
    let f = f64_of(&s["internal_force_n"], "internal_force_n");
    assert!(
        f > 0.97 * bound,
        "the squeeze rose to {f:.1} N, the friction bound of 1.2 kg is {bound:.1} N"
    );
    rig.assert_commands_accepted(1);
    let events: Vec<String> = end["events"]
        .as_array()
        .expect("events")
        .iter()
        .map(|e| e["what"].as_str().unwrap_or_default().to_string())
        .collect();
    assert_eq!(
        events,
        ["command clamp", "support removed", "load +0.8 kg"],
        "timeline events applied by clampd-emu"
    );
    let truth = rig.stop();
    // SIGTERM during the clamp: the daemon holds, the pads keep the box.
    Rig::assert_pads_press(&truth, "after SIGTERM");
    let slip = Rig::slip_since(&truth, &at_clamp);
    assert!(
        slip < HELD_MAX_SLIP_M,
        "the box slipped {:.2} mm between the pads",
        slip * 1e3
    );
    let support = f64_of(&truth["support_force_n"], "support force");
    assert!(support < 1e-6, "the table was removed: {support} N");
    let total = f64_of(&truth["contact_wrench"][0][3], "f_x")
        + f64_of(&truth["contact_wrench"][1][3], "f_x");
    eprintln!(
        "final: squeeze {f:.1} N (bound {bound:.1} N), pad normal forces {} / {} N (sum f_x {total:.1} N), slip {:.2} mm",
        truth["normal_force_n"][0],
        truth["normal_force_n"][1],
        slip * 1e3
    );
    check_candump_log(rig.candump.as_deref().expect("candump path"), &rig.dir);
    eprintln!("test time: {:.1} s", t0.elapsed().as_secs_f64());
}

/// Frames a third process may put on a bus, none of them valid for their id: (frame, counted as
/// a rejected frame, counted as a bus event).
fn malformed_frames() -> Vec<(CanFrame, bool, bool)> {
    // CAN_ERR_PROT (protocol violation) with a bit error at an unspecified location.
    let err = CanErrorFrame::new_error(0x0008, &[0, 0, 0x01, 0, 0, 0, 0, 0]).expect("error frame");
    vec![
        // TPDO1 of left_j1 (node 1) with 3 instead of 8 bytes; of left_j2 with none.
        (std_frame(0x181, &[0x37, 0x06, 0x00]), true, false),
        (std_frame(0x182, &[]), true, false),
        // A heartbeat of node 1 with 3 bytes; an EMCY of node 1 with 2.
        (std_frame(0x701, &[0x05, 0x00, 0x00]), true, false),
        (std_frame(0x081, &[0x10, 0x23]), true, false),
        // An SDO response of node 1 while no transfer runs.
        (
            std_frame(0x581, &[0x60, 0x00, 0x10, 0x00, 0, 0, 0, 0]),
            true,
            false,
        ),
        // Ids nothing on the bus uses.
        (std_frame(0x123, &[1, 2, 3, 4, 5, 6, 7, 8]), true, false),
        (std_frame(0x7E5, &[0x04]), true, false),
        (CanFrame::Error(err), false, true),
    ]
}

#[test]
fn push_and_pull_on_vcan_the_box_complies_without_slipping_through_a_flood_of_malformed_frames() {
    let t0 = Instant::now();
    let scenario = Path::new(REPO).join("vcan_tests/hil/scenarios/push_and_pull.toml");
    let mut rig = Rig::start(
        "pushpull",
        &RigOptions {
            scenario: Some(scenario),
            ..RigOptions::default()
        },
    );
    rig.start_timeline();
    rig.wait_state("clamped", CLAMP_DEADLINE);
    let at_clamp = rig.truth_now();

    // The flood: this test process writes malformed frames on vcan0 (left_j1, left_j2) for 5 s of
    // wall time, ~20 a cycle, while the daemon holds the box.
    let before = rig.status();
    let tx = open("vcan0");
    let frames = malformed_frames();
    let (mut data_sent, mut errors_sent) = (0u64, 0u64);
    let flood = Instant::now();
    while flood.elapsed() < Duration::from_secs(5) {
        for (f, counted, event) in &frames {
            tx.write_frame(f).expect("write a malformed frame on vcan0");
            data_sent += u64::from(*counted);
            errors_sent += u64::from(*event);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let rejected0 = before["frames_rejected"].as_u64().expect("frames_rejected");
    let events0 = before["bus_events"].as_u64().expect("bus_events");
    let after = rig.wait_status(
        "every malformed frame counted",
        Duration::from_secs(60),
        |s| {
            s["frames_rejected"]
                .as_u64()
                .is_some_and(|n| n >= rejected0 + data_sent)
                && s["bus_events"]
                    .as_u64()
                    .is_some_and(|n| n >= events0 + errors_sent)
        },
    );
    eprintln!(
        "flood: {data_sent} malformed data frames and {errors_sent} error frames; frames_rejected {} -> {}, bus_events {} -> {}",
        rejected0, after["frames_rejected"], events0, after["bus_events"]
    );
    // Exactly: nothing else was rejected meanwhile, and nothing of the flood went uncounted.
    assert_eq!(
        after["frames_rejected"].as_u64(),
        Some(rejected0 + data_sent),
        "frames_rejected counts each malformed data frame once: {after}"
    );
    assert_eq!(
        after["bus_events"].as_u64(),
        Some(events0 + errors_sent),
        "bus_events counts each error frame once: {after}"
    );
    assert_eq!(
        after["state"], "clamped",
        "control continues through the flood: {after}"
    );
    assert_eq!(
        after["fault_count"], 0,
        "the flood raised no fault: {after}"
    );
    assert!(
        after["cycle"].as_u64() > before["cycle"].as_u64(),
        "the loop cycled during the flood"
    );
    for n in after["nodes"].as_array().expect("nodes") {
        assert_eq!(
            n["pdo_ok"], true,
            "{}'s TPDOs still arrive: {after}",
            n["name"]
        );
    }

    let end = rig.wait_timeline(3.0, timeline_bound(3.0));
    let s = rig.status();
    assert_eq!(s["state"], "clamped", "still clamped at the end: {s}");
    assert_eq!(s["fault_count"], 0, "no fault: {s}");
    rig.assert_commands_accepted(1);
    let truth = rig.stop();
    Rig::assert_pads_press(&truth, "after the pushes and pulls and SIGTERM");
    let slip = Rig::slip_since(&truth, &at_clamp);
    assert!(
        slip < HELD_MAX_SLIP_M,
        "the box slipped {:.2} mm between the pads",
        slip * 1e3
    );
    // 10 N against the object stiffness (400 N/m): the box moves by centimetres, not millimetres.
    let push = f64_of(&end["box_displacement_box_push_m"], "box push displacement");
    assert!(
        push > 0.01 && push < 0.06,
        "the box complies with the 10 N push: {:.1} mm",
        push * 1e3
    );
    assert!(
        truth["bus_events"].as_u64().unwrap_or(0) >= errors_sent,
        "the emulator, on the same bus, got the error frames too: {truth}"
    );
    eprintln!(
        "final: slip {:.2} mm, box displacement under the push {:.1} mm",
        slip * 1e3,
        push * 1e3
    );
    eprintln!("test time: {:.1} s", t0.elapsed().as_secs_f64());
}

/// The constant-squeeze half of the paper's Fig. 5 (5a) over vcan, shortened as the optimized
/// half above: with the squeeze held at the constant 12 N (`clampd ctl squeeze constant` before
/// the clamp) the 1.2 kg (box + stacked load) slides through the pads — 12 N at μ 0.2 holds 0.49 kg
/// — as in the paper and in closed loop (`paper_experiments.rs`,
/// `constant_12n_squeeze_lets_the_box_slip_when_the_800g_load_is_stacked`: slip > 5 mm, not held);
/// the squeeze target stays at the constant, and the daemon names the slide (a `slip` warning or
/// the lost contact), never silently.
#[test]
fn stacked_loads_on_vcan_a_constant_12_n_squeeze_lets_the_box_slide_and_the_slide_is_named() {
    let t0 = Instant::now();
    let scenario = Path::new(REPO).join("vcan_tests/hil/scenarios/stacked_loads_constant.toml");
    let mut rig = Rig::start(
        "stacked-constant",
        &RigOptions {
            scenario: Some(scenario),
            ..RigOptions::default()
        },
    );
    rig.start_timeline();
    rig.wait_state("clamped", CLAMP_DEADLINE);
    let at_clamp = rig.truth_now();
    // Before the load: the 400 g box hangs in the 12 N grip.
    let before = rig.wait_timeline(1.35, timeline_bound(1.35));
    let s = rig.status();
    let target = f64_of(&s["internal_force_target_n"], "internal_force_target_n");
    assert!(
        (target - 12.0).abs() < 0.5,
        "the constant squeeze: target {target:.2} N, expected 12 N: {s}"
    );
    let slip_before = Rig::slip_since(&before, &at_clamp);
    assert!(
        slip_before < HELD_MAX_SLIP_M,
        "the 400 g box alone slipped {:.2} mm in the 12 N grip",
        slip_before * 1e3
    );
    rig.assert_commands_accepted(2);
    let end = rig.wait_timeline(3.4, timeline_bound(3.4));
    let slip = Rig::slip_since(&end, &at_clamp);
    eprintln!(
        "constant squeeze: slip {:.1} mm, pad normal forces {} N",
        slip * 1e3,
        end["normal_force_n"]
    );
    assert!(
        slip > 0.005,
        "the paper's Fig. 5a: 12 N cannot hold 1.2 kg at μ 0.2, but the box slipped only {:.2} mm",
        slip * 1e3
    );
    let log = rig.daemon.log_text();
    assert!(
        log.contains("slip: the object slid") || log.contains("pad lost contact"),
        "the slide is not named in clampd's log:\n{log}"
    );
    assert!(
        !log.contains("panicked"),
        "clampd panicked; its log:\n{log}"
    );
    let truth = rig.stop();
    assert_eq!(
        truth["holding_torque_off_commands"], 0,
        "a holding drive was sent a torque-off controlword: {truth}"
    );
    eprintln!("test time: {:.1} s", t0.elapsed().as_secs_f64());
}

/// The paper's Fig. 9 over vcan, shortened (`left_arm_push.toml`, 3.4 s): an 80 N push on the left
/// elbow from 1.3 s drives left j6 (model index 5) into its 0.8 rad limit while the box is clamped;
/// the HQP's bounds (eq. 14/15) hold it there. Asserted from the emulator's truth, every physics
/// cycle from 1.3 s on (`--watch-from`): the true left j6 reaches the limit (within 2 mrad: the
/// servo's deflection under the wrist's weight, as `paper_experiments.rs` allows) and never
/// exceeds it; the daemon warns `left_j6 near its limit` and stays `clamped` without a fault; the
/// box stays in the grip (slip < 5 mm). The daemon runs with `position_margin = 0`, as the
/// scenario's `[controller]` sets it in `clampd-sim`.
#[test]
fn left_arm_push_on_vcan_drives_left_j6_into_its_limit_and_the_bounds_hold_it() {
    const J6: usize = 5;
    const J6_LIMIT: f64 = 0.8;
    let t0 = Instant::now();
    let scenario = Path::new(REPO).join("vcan_tests/hil/scenarios/left_arm_push.toml");
    let mut rig = Rig::start(
        "left-arm-push",
        &RigOptions {
            scenario: Some(scenario),
            emu_args: vec!["--watch-from".into(), "1.3".into()],
            hqp_position_margin: Some(0.0),
            ..RigOptions::default()
        },
    );
    rig.start_timeline();
    rig.wait_state("clamped", CLAMP_DEADLINE);
    let at_clamp = rig.truth_now();
    let end = rig.wait_timeline(3.4, timeline_bound(3.4));
    let s = rig.status();
    assert_eq!(s["state"], "clamped", "still clamped after the push: {s}");
    assert!(s["fault"].is_null(), "no fault: {s}");
    let max_j6 = f64_of(
        &end["watch"]["max_joint_positions_rad"][J6],
        "watch.max_joint_positions_rad",
    );
    eprintln!(
        "left j6 max {max_j6:.6} rad (limit {J6_LIMIT}); watched {} cycles",
        end["watch"]["cycles"]
    );
    assert!(
        max_j6 >= J6_LIMIT - 2e-3,
        "the push did not drive left j6 to its limit: max {max_j6:.5} rad"
    );
    assert!(
        max_j6 <= J6_LIMIT,
        "left j6 went past its limit: max {max_j6:.6} rad"
    );
    let log = rig.daemon.log_text();
    assert!(
        log.contains("left_j6 near its limit"),
        "no joint-limit warning for left_j6 in clampd's log:\n{log}"
    );
    rig.assert_commands_accepted(1);
    let truth = rig.stop();
    Rig::assert_pads_press(&truth, "after the push");
    let slip = Rig::slip_since(&truth, &at_clamp);
    assert!(
        slip < HELD_MAX_SLIP_M,
        "the box slipped {:.2} mm in the push",
        slip * 1e3
    );
    eprintln!("test time: {:.1} s", t0.elapsed().as_secs_f64());
}
