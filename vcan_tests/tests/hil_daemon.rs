//! HIL: the real `clampd` binary (`clampd run`, SocketCAN) against `clampd-emu` (the emulated robot
//! on SocketCAN) over vcan0..vcan7, both as child processes: start-up to cyclic operation and the
//! operator status, then faults while the box is clamped — a node that stops its heartbeat, an
//! interface taken down and brought back, and an EMCY from a drive — each named by the daemon;
//! and the rows of the README's fault table that were tested only on the in-memory bus: a stale
//! and a saturated F/T sensor, missing PDOs on a drive bus, and the error frames a CAN driver
//! sends (error-passive then error-active: a warning; bus-off then restarted: a fault), injected on
//! vcan6 by the test as a real controller's driver would report them.
//!
//! See `hil_support/daemon.rs` for the rig (pace 0.02, timeline alignment). Run with
//! `scripts/hil.sh`.

mod hil_support;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use hil_support::daemon::{CLAMP_DEADLINE, CONTACT_N, HELD_MAX_SLIP_M, REPO, Rig, RigOptions};
use socketcan::{CanErrorFrame, CanFrame, Socket};

/// The nodes of docs/CONVENTIONS.md: (name, bus, node id), in the configuration's node table order.
const TOPOLOGY: [(&str, &str, u64); 16] = [
    ("left_j1", "can0", 1),
    ("left_j2", "can0", 2),
    ("left_j3", "can1", 3),
    ("left_j4", "can1", 4),
    ("left_j5", "can2", 5),
    ("left_j6", "can2", 6),
    ("left_j7", "can3", 7),
    ("right_j1", "can4", 11),
    ("right_j2", "can4", 12),
    ("right_j3", "can5", 13),
    ("right_j4", "can5", 14),
    ("right_j5", "can6", 15),
    ("right_j6", "can6", 16),
    ("right_j7", "can7", 17),
    ("left_ft", "can3", 40),
    ("right_ft", "can7", 41),
];

fn f64_of(v: &serde_json::Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"))
}

#[test]
fn clampd_on_vcan_reaches_hold_with_all_sixteen_nodes_operational_and_reports_its_status() {
    let t0 = Instant::now();
    let mut rig = Rig::start("hold", &RigOptions::default());
    let s = rig.status();
    // The operator status of the running daemon, field by field.
    assert_eq!(s["state"], "hold", "{s}");
    assert!(s["fault"].is_null(), "no latched fault in hold: {s}");
    assert_eq!(s["fault_count"], 0, "faults in hold: {s}");
    assert_eq!(
        s["recording"], false,
        "no telemetry recording was started: {s}"
    );
    let nodes = s["nodes"].as_array().expect("nodes");
    for (n, (name, bus, id)) in nodes.iter().zip(TOPOLOGY) {
        assert_eq!(n["name"], name, "node table order: {n}");
        assert_eq!(n["bus"], bus, "{name}'s bus: {n}");
        assert_eq!(n["node"], id, "{name}'s node id: {n}");
        assert_eq!(n["pdo_ok"], true, "{name}'s TPDOs arrive: {n}");
        assert_eq!(n["fault"], false, "{name} has no fault: {n}");
    }
    // The loop runs at the rig's pace: at 0.02 a 1 kHz configuration at 20 Hz, 50 ms a cycle.
    let period = f64_of(&s["loop"]["period_ms"], "loop.period_ms");
    let want = 1.0 / hil_support::daemon::pace();
    assert!(
        (period - want).abs() < 1e-6,
        "loop period {period} ms, expected {want} ms"
    );
    assert_eq!(
        s["rt"]["memory_locked"], false,
        "the HIL configuration sets rt.mlockall = false: {s}"
    );
    // The object pose estimate (the midpoint of the pads) is the box centre of the default scenario
    // (the pads stand 4 mm off its faces).
    let p = &s["object_pose"]["position"];
    let box_centre = [0.40, 0.0, 0.20];
    for k in 0..3 {
        let x = f64_of(&p[k], "object_pose.position");
        assert!(
            (x - box_centre[k]).abs() < 0.01,
            "object pose estimate {p} is not the box centre {box_centre:?}"
        );
    }
    for key in ["frames_rejected", "bus_events"] {
        assert!(s[key].is_u64(), "status.{key} is a counter: {s}");
    }
    // The loop advances: a later status has a later cycle.
    let c0 = s["cycle"].as_u64().expect("cycle");
    let s2 = rig.wait_status("a later cycle", Duration::from_secs(30), |x| {
        x["cycle"].as_u64().is_some_and(|c| c > c0)
    });
    assert_eq!(s2["state"], "hold", "{s2}");
    let truth = rig.stop();
    // Holding does not squeeze: the pads (placed 4 mm from the box) never touched it, and the
    // table carries the box.
    for side in 0..2 {
        let n = f64_of(&truth["normal_force_n"][side], "normal force");
        assert!(
            n < CONTACT_N,
            "pad {side} pressed on the box while holding: {n} N; {truth}"
        );
    }
    let support = f64_of(&truth["support_force_n"], "support force");
    assert!(
        support > 1.0,
        "the table does not carry the box: {support} N; {truth}"
    );
    eprintln!("test time: {:.1} s", t0.elapsed().as_secs_f64());
}

fn ip_link(iface: &str, state: &str) {
    let st = Command::new("ip")
        .args(["link", "set", "dev", iface, state])
        .status()
        .expect("run ip");
    assert!(
        st.success(),
        "ip link set dev {iface} {state}: {st} (needs root or CAP_NET_ADMIN)"
    );
}

/// `reset-fault` until the daemon accepts it (the cause must be gone first), then `hold`.
fn reset_fault_until_accepted(rig: &mut Rig, why: &str) {
    let t0 = Instant::now();
    loop {
        let (ok, out, err) = rig.ctl(&["reset-fault"]);
        if ok && out.trim() == "ok" {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(90),
            "reset-fault after {why} not accepted within 90 s: {out} {err}; clampd log:\n{}",
            rig.daemon.log_text()
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    let s = rig.wait_state("hold", Duration::from_secs(30));
    assert!(s["fault"].is_null(), "fault cleared after {why}: {s}");
}

#[test]
fn faults_on_vcan_are_named_by_node_and_bus_latch_fault_and_keep_the_box_clamped() {
    let t0 = Instant::now();
    let scenario = Path::new(REPO).join("vcan_tests/hil/scenarios/faults.toml");
    let mut rig = Rig::start(
        "faults",
        &RigOptions {
            scenario: Some(scenario),
            ..RigOptions::default()
        },
    );
    rig.start_timeline();
    rig.wait_state("clamped", CLAMP_DEADLINE);
    rig.assert_commands_accepted(1);
    // The box hangs in the grip once the table is gone (0.95 s).
    let clamped = rig.wait_timeline(1.0, Duration::from_secs(120));
    Rig::assert_pads_press(&clamped, "clamped, table removed");

    // 1. left_j4 (can1, node 4) stops its heartbeat at 1.1 s: the daemon names the node, latches
    //    Fault and holds; the box stays between the pads.
    let s = rig.wait_status("the heartbeat fault", Duration::from_secs(120), |s| {
        s["state"] == "fault"
    });
    let fault = s["fault"].as_str().unwrap_or_default().to_string();
    assert!(
        fault.contains("heartbeat lost") && fault.contains("left_j4 (can1 node 4)"),
        "the fault names the node whose heartbeat stopped: {s}"
    );
    let j4 = &s["nodes"][3];
    assert_eq!(j4["name"], "left_j4");
    assert_eq!(
        j4["heartbeat_ok"], false,
        "left_j4's heartbeat is reported lost: {j4}"
    );
    let others_ok = s["nodes"]
        .as_array()
        .expect("nodes")
        .iter()
        .filter(|n| n["name"] != "left_j4")
        .all(|n| n["heartbeat_ok"] == true);
    assert!(others_ok, "only left_j4 lost its heartbeat: {s}");
    // While its heartbeat is missing, reset-fault is refused (the cause is still present).
    let (ok, out, err) = rig.ctl(&["reset-fault"]);
    let t_now = rig.truth_now()["timeline_s"].as_f64().unwrap_or(0.0);
    if t_now < 1.35 {
        assert!(
            !ok,
            "reset-fault accepted while left_j4's heartbeat is missing: {out} {err}"
        );
        assert!(
            format!("{out}{err}").contains("heartbeat_lost"),
            "the refusal names the cause: {out} {err}"
        );
    }
    let during = rig.wait_timeline(1.35, Duration::from_secs(120));
    Rig::assert_pads_press(&during, "heartbeat fault latched");
    let slip = Rig::slip_since(&during, &clamped);
    assert!(
        slip < HELD_MAX_SLIP_M,
        "the box slipped {:.2} mm in the heartbeat fault",
        slip * 1e3
    );
    // The heartbeat comes back at 1.4 s: reset-fault is accepted, the daemon holds.
    reset_fault_until_accepted(&mut rig, "the heartbeat came back");
    let t_reset = rig.truth_now()["timeline_s"].as_f64().unwrap_or(0.0);
    assert!(
        t_reset < 2.0,
        "the heartbeat phase ended at {t_reset} s, too close to the EMCY at 2.2 s"
    );

    // 2. vcan5 (bus can5: right_j3, right_j4) goes down for 4 s of wall time: the daemon names the
    //    bus (bus-off), holds, keeps the other buses; once it is up again it logs the recovery and
    //    accepts reset-fault.
    let before = rig.status();
    ip_link("vcan5", "down");
    let s = rig.wait_status("the bus-off fault", Duration::from_secs(60), |s| {
        s["state"] == "fault"
    });
    let fault = s["fault"].as_str().unwrap_or_default().to_string();
    assert!(
        fault.contains("bus-off on can5"),
        "the fault names the bus whose interface went down: {s}"
    );
    std::thread::sleep(Duration::from_secs(4));
    let down = rig.status();
    let cycles = |s: &serde_json::Value| s["cycle"].as_u64().expect("cycle");
    assert!(
        cycles(&down) > cycles(&before),
        "the loop keeps cycling with an interface down: {before} then {down}"
    );
    // The drives on the other buses still answer every cycle.
    for n in down["nodes"].as_array().expect("nodes") {
        if n["bus"] != "can5" {
            assert_eq!(
                n["pdo_ok"], true,
                "{} on another bus lost its TPDOs: {down}",
                n["name"]
            );
        }
    }
    ip_link("vcan5", "up");
    let t_up = Instant::now();
    while !rig.daemon.log_text().contains("can5 recovered") {
        rig.daemon.assert_running();
        assert!(
            t_up.elapsed() < Duration::from_secs(60),
            "no `can5 recovered` in the log within 60 s of the interface coming back; clampd log:\n{}",
            rig.daemon.log_text()
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    reset_fault_until_accepted(&mut rig, "vcan5 came back");
    let after = rig.truth_now();
    Rig::assert_pads_press(&after, "after the interface outage");
    let slip = Rig::slip_since(&after, &clamped);
    assert!(
        slip < HELD_MAX_SLIP_M,
        "the box slipped {:.2} mm by the end of the interface outage",
        slip * 1e3
    );
    assert!(
        after["bus_outages"].as_u64().unwrap_or(0) >= 1,
        "the emulator saw the outage: {after}"
    );
    let t_iface = after["timeline_s"].as_f64().unwrap_or(0.0);
    assert!(
        t_iface < 2.15,
        "the interface phase ended at {t_iface} s, after the EMCY scheduled at 2.2 s"
    );

    // 3. right_j2 (can4, node 12) sends EMCY 0x2310 and goes to Fault at 2.2 s: named, latched.
    let s = rig.wait_status("the EMCY fault", Duration::from_secs(120), |s| {
        s["state"] == "fault"
    });
    let fault = s["fault"].as_str().unwrap_or_default().to_string();
    assert!(
        fault.contains("EMCY from right_j2 (can4 node 12)") && fault.contains("0x2310"),
        "the fault names the drive and its EMCY code: {s}"
    );
    assert_eq!(s["nodes"][8]["name"], "right_j2");
    assert_eq!(s["nodes"][8]["fault"], true, "right_j2 is flagged: {s}");
    let log = rig.daemon.log_text();
    assert!(
        !log.contains("panicked"),
        "clampd panicked; its log:\n{log}"
    );
    rig.stop();
    eprintln!("test time: {:.1} s", t0.elapsed().as_secs_f64());
}

/// SocketCAN error classes and controller bits (linux/can/error.h) of the frames a CAN driver
/// sends, which the test injects on vcan6.
const CAN_ERR_CRTL: u32 = 0x0000_0004;
const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
const CAN_ERR_RESTARTED: u32 = 0x0000_0100;
const CAN_ERR_CNT: u32 = 0x0000_0200;
const CAN_ERR_CRTL_TX_PASSIVE: u8 = 0x20;
const CAN_ERR_CRTL_ACTIVE: u8 = 0x40;

fn inject_error(iface: &str, class: u32, data: [u8; 8]) {
    let sock = hil_support::open(iface);
    let frame = CanErrorFrame::new_error(class, &data).expect("error frame");
    sock.write_frame(&CanFrame::Error(frame))
        .unwrap_or_else(|e| panic!("inject an error frame on {iface}: {e}"));
}

/// Waits until the daemon's log (from byte `from`) contains `line`.
fn wait_log(rig: &mut Rig, from: usize, line: &str, bound: Duration) {
    let t0 = Instant::now();
    loop {
        let log = rig.daemon.log_text();
        if log.get(from..).is_some_and(|l| l.contains(line)) {
            return;
        }
        rig.daemon.assert_running();
        assert!(
            t0.elapsed() < bound,
            "no `{line}` in clampd's log within {bound:?}; its log:\n{log}"
        );
        std::thread::sleep(Duration::from_millis(300));
    }
}

/// Waits for the fault state and checks its message has every one of `parts`.
fn wait_fault_naming(rig: &mut Rig, parts: &[&str], bound: Duration) -> serde_json::Value {
    let s = rig.wait_status(parts[0], bound, |s| s["state"] == "fault");
    let fault = s["fault"].as_str().unwrap_or_default();
    assert!(
        parts.iter().all(|p| fault.contains(p)),
        "the fault names {parts:?}: {s}"
    );
    s
}

#[test]
fn stale_and_saturated_ft_missing_pdos_and_driver_error_frames_on_vcan_are_named_and_keep_the_box_clamped()
 {
    let t0 = Instant::now();
    let scenario = Path::new(REPO).join("vcan_tests/hil/scenarios/sensor_faults.toml");
    let mut rig = Rig::start(
        "sensor-faults",
        &RigOptions {
            scenario: Some(scenario),
            ..RigOptions::default()
        },
    );
    rig.start_timeline();
    rig.wait_state("clamped", CLAMP_DEADLINE);
    let clamped = rig.wait_timeline(1.0, Duration::from_secs(120));
    Rig::assert_pads_press(&clamped, "clamped, table removed");
    let held = |rig: &Rig, when: &str| {
        let t = rig.truth_now();
        Rig::assert_pads_press(&t, when);
        let slip = Rig::slip_since(&t, &clamped);
        assert!(
            slip < HELD_MAX_SLIP_M,
            "{when}: the box slipped {:.2} mm",
            slip * 1e3
        );
    };

    // 1. left_ft (can3, node 40) repeats one sample from 1.10 s: named after 25 cycles, Fault,
    //    hold; reset-fault once it is fresh again (1.20 s).
    let s = wait_fault_naming(
        &mut rig,
        &["F/T sensor stale for", "left_ft (can3 node 40)"],
        Duration::from_secs(120),
    );
    assert_eq!(s["nodes"][14]["name"], "left_ft");
    held(&rig, "F/T stale");
    reset_fault_until_accepted(&mut rig, "left_ft is fresh again");
    held(&rig, "after the stale F/T");

    // 2. right_ft (can7, node 41) reads 2000 N from 1.45 s: named, Fault; reset after 1.50 s.
    wait_fault_naming(
        &mut rig,
        &["F/T sensor saturated or non-finite: right_ft (can7 node 41)"],
        Duration::from_secs(120),
    );
    held(&rig, "F/T saturated");
    reset_fault_until_accepted(&mut rig, "right_ft is in range again");

    // 3. Every frame on can2 lost for 30 cycles from 1.75 s: the TPDOs of left_j5/left_j6 missing
    //    past the 25-cycle bound, named by node; reset once they are back.
    let s = wait_fault_naming(
        &mut rig,
        &["TPDO missing for", "left_j"],
        Duration::from_secs(120),
    );
    let fault = s["fault"].as_str().unwrap_or_default();
    assert!(
        fault.contains("(can2 node 5)") || fault.contains("(can2 node 6)"),
        "the missing TPDOs are named on can2: {s}"
    );
    held(&rig, "PDOs missing");
    reset_fault_until_accepted(&mut rig, "can2's PDOs are back");
    let t_pdo = rig.truth_now()["timeline_s"].as_f64().unwrap_or(0.0);
    assert!(
        t_pdo < 2.3,
        "the PDO phase ended at {t_pdo} s, too late for the error frames"
    );

    // 4. vcan6 (right_j5, right_j6): error-passive with counters, then error-active, as a driver
    //    reports them: a warning each, no fault, control continues in hold.
    let from = rig.daemon.log_text().len();
    let c0 = rig.status()["cycle"].as_u64().expect("cycle");
    inject_error(
        "vcan6",
        CAN_ERR_CRTL | CAN_ERR_CNT,
        [0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 130, 5],
    );
    wait_log(
        &mut rig,
        from,
        "can6 is error-passive",
        Duration::from_secs(30),
    );
    inject_error(
        "vcan6",
        CAN_ERR_CRTL,
        [0, CAN_ERR_CRTL_ACTIVE, 0, 0, 0, 0, 0, 0],
    );
    wait_log(&mut rig, from, "can6 recovered", Duration::from_secs(30));
    let s = rig.wait_status(
        "cycles after the error-passive episode",
        Duration::from_secs(30),
        |s| s["cycle"].as_u64().is_some_and(|c| c > c0 + 10),
    );
    assert_eq!(s["state"], "hold", "error-passive is a warning only: {s}");
    assert!(s["fault"].is_null(), "error-passive latched a fault: {s}");

    // 5. Bus-off on vcan6, then the driver's restart: Fault naming the bus, then recovered and
    //    reset-fault accepted; the box still clamped.
    let from = rig.daemon.log_text().len();
    inject_error("vcan6", CAN_ERR_BUSOFF, [0; 8]);
    wait_fault_naming(&mut rig, &["bus-off on can6"], Duration::from_secs(30));
    held(&rig, "bus-off");
    // Until the driver restarts the controller, reset-fault is refused and names the cause.
    let (ok, out, err) = rig.ctl(&["reset-fault"]);
    assert!(
        !ok && format!("{out}{err}").contains("bus_off"),
        "reset-fault while can6's controller is off: accepted or unnamed: {out} {err}"
    );
    inject_error("vcan6", CAN_ERR_RESTARTED, [0; 8]);
    wait_log(&mut rig, from, "can6 recovered", Duration::from_secs(30));
    reset_fault_until_accepted(&mut rig, "can6 restarted");
    held(&rig, "after the bus-off");

    let log = rig.daemon.log_text();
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

/// Issue 15 item 5 / issue 22 item 5: a bus of third-party drives. On can6 both drives (right_j5,
/// node 15; right_j6, node 16) are `vcan_tests/hil/cia402_drive.py`: python-canopen LocalNodes
/// whose object dictionaries are built from the EDS the configuration names for the joints
/// (`config/devices/clampd-emu-drive.eds`), with a CiA 402 state machine and CSP written in
/// python, not in clampd's code; the emulator's own drives of those joints are silent. `clampd
/// run` brings all 16 nodes up (Rig::start: `hold`, every node operational with its heartbeat),
/// and the python drives show what the daemon did to them: the NMT sequence, CSP (mode 8), the
/// CiA 402 enable sequence to Operation enabled, SYNC-driven PDOs, a held position equal to the
/// joint's true angle they started at (no jump at the enable), and on SIGTERM the daemon's safe
/// stop: Quick stop active, never a transition that drops torque. The same rig has a mixed bus
/// too: left_j5 on can2 is the emulator's Elmo-like drive (`config/devices/elmo-like-drive.eds`:
/// 0x60C2:2 fixed, no 0x6062, TPDO2 on out of the box), left_j6 beside it clampd's; the Elmo-like
/// drive is enabled with the others.
#[test]
fn third_party_python_canopen_drives_built_from_the_eds_are_brought_up_by_clampd_run_and_held() {
    let t0 = Instant::now();
    let mut rig = Rig::start(
        "pydrives",
        &RigOptions {
            python_drives: vec![15, 16],
            // A mixed bus as well (issue 15 item 5): left_j5 is the emulator's Elmo-like drive
            // (its description), left_j6 on the same bus clampd's.
            devices: vec![(
                "left_j5".into(),
                "config/devices/elmo-like-drive.eds".into(),
            )],
            ..RigOptions::default()
        },
    );
    let truth = rig.truth_now();
    assert_eq!(
        truth["drives"][4]["variant"], "ElmoLike",
        "{}",
        truth["drives"]
    );
    assert_eq!(
        truth["drives"][5]["variant"], "Clampd",
        "{}",
        truth["drives"]
    );
    let s = rig.status();
    for (k, name) in [(11, "right_j5"), (12, "right_j6")] {
        let n = &s["nodes"][k];
        assert_eq!(n["name"], name, "{s}");
        assert_eq!(n["bus"], "can6", "{n}");
        assert_eq!(n["pdo_ok"], true, "{name}'s TPDOs from python arrive: {n}");
        assert_eq!(n["fault"], false, "{name}: {n}");
    }
    // 100 more SYNC rounds (5 s of wall time at pace 0.02) with the python drives answering.
    let c0 = s["cycle"].as_u64().expect("cycle");
    let s = rig.wait_status("100 more cycles", Duration::from_secs(120), |x| {
        x["cycle"].as_u64().is_some_and(|c| c > c0 + 100)
    });
    assert_eq!(s["state"], "hold", "{s}");
    assert!(s["fault"].is_null(), "{s}");
    let truth = rig.truth_now();
    assert_eq!(
        truth["drives"][4]["state"], "OperationEnabled",
        "the Elmo-like left_j5 enabled: {}",
        truth["drives"][4]
    );
    for d in &rig.python {
        let l = d.lines();
        let at = |want: &str| {
            l.iter()
                .position(|x| x == want)
                .unwrap_or_else(|| panic!("{}: no `{want}` in {l:?}", d.joint))
        };
        // NMT: reset by the master (a second boot-up) and started; the set-up in between.
        let op = at("nmt OPERATIONAL");
        assert!(
            at("mode 8") < at("state OPERATION_ENABLED"),
            "{}: {l:?}",
            d.joint
        );
        assert!(
            op < at("sync"),
            "{}: PDOs only in Operational: {l:?}",
            d.joint
        );
        // The enable sequence, in order, and nothing that drops torque after it.
        let (rtso, so, oe) = (
            at("state READY_TO_SWITCH_ON"),
            at("state SWITCHED_ON"),
            at("state OPERATION_ENABLED"),
        );
        assert!(rtso < so && so < oe, "{}: enable sequence {l:?}", d.joint);
        assert!(
            !l[oe..]
                .iter()
                .any(|x| x.starts_with("state ") && x != "state OPERATION_ENABLED"),
            "{}: left Operation enabled while the daemon ran: {l:?}",
            d.joint
        );
        // The daemon held the drive where it stood: every reported position is the start.
        let positions: Vec<i64> = l
            .iter()
            .filter_map(|x| x.strip_prefix("syncs "))
            .filter_map(|x| x.split_whitespace().nth(2)?.parse().ok())
            .collect();
        assert!(!positions.is_empty(), "{}: no sync report: {l:?}", d.joint);
        assert!(
            positions.iter().all(|&p| p == i64::from(d.start_counts)),
            "{}: position moved from {} counts in hold: {positions:?}",
            d.joint,
            d.start_counts
        );
    }
    rig.stop();
    for d in &rig.python {
        d.wait_line("state QUICK_STOP_ACTIVE", false, Duration::from_secs(30));
        let l = d.lines();
        assert!(
            !l.iter()
                .any(|x| x == "state SWITCH_ON_DISABLED" || x == "state FAULT"),
            "{}: a torque-dropping state after the enable: {l:?}",
            d.joint
        );
    }
    eprintln!("test time: {:.1} s", t0.elapsed().as_secs_f64());
}
