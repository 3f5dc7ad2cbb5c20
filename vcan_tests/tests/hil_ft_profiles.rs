//! HIL: the real `clampd run` against `clampd-emu` over vcan with plain-CAN F/T sensors, chosen
//! only by the configuration both read: the left sensor ATI-style (polled before each SYNC, base
//! id 0x020 on can3), the right one Robotous-style (200 Hz stream, asked its identity at start-up,
//! on can7). A push on the box (push_box, 3 simulated seconds) with the physical facts of the
//! closed-loop test (`ft_profiles.rs`): the box held, slip ≤ 1 mm, both pads pressing; and from
//! the daemon's candump log, that neither sensor was sent an NMT command or an SDO request while
//! both protocols ran.
//!
//! See `hil_support/daemon.rs` for the rig (pace 0.02). Run with `scripts/hil.sh`.

mod hil_support;

use std::path::Path;
use std::time::{Duration, Instant};

use hil_support::daemon::{
    CLAMP_DEADLINE, PLAIN_ATI_BASE_ID, REPO, Rig, RigOptions, wall_per_sim_s,
};
use hil_support::parse_log_line;

/// Slip bound of the closed-loop profile tests (`ft_profiles::assert_push_box_holds`).
const MAX_SLIP_M: f64 = 0.001;

/// The node labels of the two sensors in the shipped configuration (left 40, right 41): what an
/// NMT command or SDO request to them would carry.
const SENSOR_NODES: [u8; 2] = [40, 41];

#[derive(Default, Debug)]
struct BusFacts {
    nmt_to_sensors: Vec<String>,
    sdo_to_sensors: Vec<String>,
    canopen_sensor_pdos: usize,
    ati_requests: usize,
    ati_replies: [usize; 2],
    robotous_commands: Vec<u8>,
    robotous_replies: [usize; 2],
}

/// What the daemon's candump log shows of the sensors.
fn bus_facts(path: &Path) -> BusFacts {
    let text = std::fs::read_to_string(path).expect("candump log written");
    let mut f = BusFacts::default();
    let base = PLAIN_ATI_BASE_ID;
    for line in text.lines() {
        let l = parse_log_line(line).unwrap_or_else(|e| panic!("candump log: {e}"));
        let ('D', id, false, data) = l.frame else {
            continue;
        };
        let Ok(id) = u16::try_from(id) else { continue };
        let node_of = |cob: u16, fc: u16| (cob & 0x780 == fc).then_some((cob & 0x7F) as u8);
        if id == 0x000 && data.len() == 2 && SENSOR_NODES.contains(&data[1]) {
            f.nmt_to_sensors.push(line.to_owned());
        }
        if let Some(n) = node_of(id, 0x600)
            && SENSOR_NODES.contains(&n)
        {
            f.sdo_to_sensors.push(line.to_owned());
        }
        if [0x1A8, 0x2A8, 0x1A9, 0x2A9].contains(&id) {
            f.canopen_sensor_pdos += 1;
        }
        match (l.iface.as_str(), id) {
            ("vcan3", i) if i == base && data.first() == Some(&0x02) => f.ati_requests += 1,
            ("vcan3", i) if i == base + 5 => f.ati_replies[0] += 1,
            ("vcan3", i) if i == base + 6 => f.ati_replies[1] += 1,
            ("vcan7", 0x064) => f.robotous_commands.push(data.first().copied().unwrap_or(0)),
            ("vcan7", 0x001) => f.robotous_replies[0] += 1,
            ("vcan7", 0x002) => f.robotous_replies[1] += 1,
            _ => {}
        }
    }
    f
}

#[test]
fn push_box_on_vcan_with_ati_and_robotous_sensors_holds_the_box_and_sends_them_no_nmt_or_sdo() {
    let t0 = Instant::now();
    let scenario = Path::new(REPO).join("vcan_tests/hil/scenarios/push_box.toml");
    let mut rig = Rig::start(
        "ftprofiles",
        &RigOptions {
            scenario: Some(scenario),
            candump: true,
            plain_sensors: true,
            ..RigOptions::default()
        },
    );
    rig.start_timeline();
    rig.wait_state("clamped", CLAMP_DEADLINE);
    let at_clamp = rig.truth_now();
    let bound = Duration::from_secs_f64(2.0 * 3.0 * wall_per_sim_s() + 60.0);
    let end = rig.wait_timeline(3.0, bound);
    let s = rig.status();
    assert_eq!(s["state"], "clamped", "still clamped at the end: {s}");
    assert_eq!(s["fault_count"], 0, "no fault: {s}");
    rig.assert_commands_accepted(1);
    let truth = rig.stop();
    Rig::assert_pads_press(&truth, "after the push and SIGTERM");
    let slip = Rig::slip_since(&truth, &at_clamp);
    assert!(
        slip <= MAX_SLIP_M,
        "the box slipped {:.2} mm between the pads (at most 1 mm)",
        slip * 1e3
    );
    let push = end["box_displacement_box_push_m"]
        .as_f64()
        .expect("box push displacement");
    assert!(
        push > 0.01 && push < 0.06,
        "the box complies with the 10 N push: {:.1} mm",
        push * 1e3
    );
    let log = rig.candump.clone().expect("candump path");
    let f = bus_facts(&log);
    eprintln!("bus: {f:?}");
    assert!(
        f.nmt_to_sensors.is_empty(),
        "NMT to a plain sensor: {:?}",
        f.nmt_to_sensors
    );
    assert!(
        f.sdo_to_sensors.is_empty(),
        "SDO to a plain sensor: {:?}",
        f.sdo_to_sensors
    );
    assert_eq!(f.canopen_sensor_pdos, 0, "no CANopen F/T TPDO on the buses");
    // Both protocols ran: the ATI request before every SYNC and its two replies; the Robotous
    // identity query (stop, 0x01, 0x02, 0x03), then stop, rate, start, and its 200 Hz stream.
    assert!(f.ati_requests > 1000, "ATI requests: {}", f.ati_requests);
    assert!(
        f.ati_replies[0] > 1000 && f.ati_replies[1] > 1000,
        "ATI replies: {:?}",
        f.ati_replies
    );
    assert_eq!(
        f.robotous_commands.get(..7),
        Some(&[0x0C, 0x01, 0x02, 0x03, 0x0C, 0x0F, 0x0B][..]),
        "Robotous commands: {:?}",
        f.robotous_commands
    );
    assert!(
        f.robotous_replies[0] > 200 && f.robotous_replies[0] == f.robotous_replies[1],
        "Robotous replies: {:?}",
        f.robotous_replies
    );
    // Polled every cycle vs. one sample in five: the stream is about a fifth of the polls.
    let ratio = f.robotous_replies[0] as f64 / f.ati_replies[0] as f64;
    assert!(
        (0.15..0.3).contains(&ratio),
        "Robotous / ATI samples {ratio:.3}"
    );
    eprintln!(
        "final: slip {:.2} mm, push {:.1} mm, pads {} / {} N",
        slip * 1e3,
        push * 1e3,
        truth["normal_force_n"][0],
        truth["normal_force_n"][1]
    );
    eprintln!("test time: {:.1} s", t0.elapsed().as_secs_f64());
}
