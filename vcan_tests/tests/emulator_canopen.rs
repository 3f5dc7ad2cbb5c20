//! The emulated robot behind CANopen on in-memory buses, driven by `can_protocol`'s master: bring-up,
//! CiA 402 enable, cyclic synchronous position, currents, both F/T sensors, lockstep determinism and
//! injected faults.

use std::time::Duration;

use can_protocol::master::{BusMaster, DriveSpec, Master, MasterConfig, MasterEvent, NodeSpec};
use can_protocol::nmt::NodeEvent;
use can_protocol::{Instant, MemoryBus, MemoryPort, NodeId};
use ft_sensor::{Calibration, Condition, DriverConfig, FtDriver, SensorId, Side};
use vcan_tests::emulator::{Emulator, EmulatorConfig, Fault, Topology};
use vcan_tests::physics::setup::{DEFAULT_URDF, default_box_pose, load_robot, world_at_box};
use vcan_tests::physics::{NJ, WorldParams};

struct Rig {
    emu: Emulator<MemoryPort>,
    master: Master<MemoryPort>,
    fts: [FtDriver; 2],
    cycle: u64,
    events: Vec<(usize, MasterEvent)>,
    _buses: Vec<MemoryBus>,
}

const JOINT_NAMES: [&str; 7] = ["j1", "j2", "j3", "j4", "j5", "j6", "j7"];

/// The emulated robot at the default box pose on the default topology's in-memory buses.
fn emulator(config: EmulatorConfig) -> (Emulator<MemoryPort>, Vec<MemoryBus>, Topology) {
    let robot = load_robot(DEFAULT_URDF).expect("robot");
    let world =
        world_at_box(&robot, WorldParams::default(), &default_box_pose(), 0.05).expect("world");
    let topo = Topology::default();
    let buses: Vec<MemoryBus> = (0..topo.bus_count)
        .map(|i| MemoryBus::new(&format!("can{i}")))
        .collect();
    let emu_ports = buses.iter().map(|b| b.attach()).collect();
    let emu = Emulator::new(emu_ports, world, config).expect("emulator");
    (emu, buses, topo)
}

fn rig(faults: Vec<Fault>) -> Rig {
    let (emu, buses, topo) = emulator(EmulatorConfig {
        faults,
        ..EmulatorConfig::default()
    });
    let mut master = Master::new();
    for b in &buses {
        master.add_bus(BusMaster::new(b.attach(), MasterConfig::default()));
    }
    for j in 0..NJ {
        let p = topo.joint(j).expect("placement");
        let arm = if j < 7 { "left" } else { "right" };
        let spec = DriveSpec {
            joint: format!("{arm}_{}", JOINT_NAMES[j % 7]),
            node: NodeId::new(p.node).expect("node"),
            units: emu.joint_units(j).expect("units").clone(),
        };
        let idx = master.add_drive(p.bus, spec).expect("drive");
        assert_eq!(idx, j, "global joint index follows the joint order");
    }
    let mut fts = Vec::new();
    for (s, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let p = topo.force_torque(s).expect("placement");
        let id = SensorId::new(side, NodeId::new(p.node).expect("node"));
        let setup = ft_sensor::setup::setup_ops(id, 50);
        master.buses_mut()[p.bus]
            .add_node(NodeSpec {
                name: format!("{side}_ft"),
                node: id.node,
                setup,
            })
            .expect("ft node");
        fts.push(
            FtDriver::new(
                DriverConfig::urdf_default(id),
                Calibration::factory_default(),
            )
            .expect("driver"),
        );
    }
    let fts = [fts.remove(0), fts.remove(0)];
    Rig {
        emu,
        master,
        fts,
        cycle: 0,
        events: Vec::new(),
        _buses: buses,
    }
}

impl Rig {
    fn now(&self) -> Instant {
        Instant::from_micros(self.cycle * 1000)
    }

    /// One master cycle: SYNC, the emulator answers, the master reads and sends RPDOs.
    fn step(&mut self) {
        let now = self.now();
        self.master.sync(now).expect("sync");
        self.emu.poll(now);
        let fts = &mut self.fts;
        self.master
            .receive(now, &mut |_bus, f| {
                for d in fts.iter_mut() {
                    d.accept_frame(f);
                }
            })
            .expect("receive");
        self.master.transmit(now).expect("transmit");
        self.emu.poll(now);
        while let Some(e) = self.master.next_event() {
            self.events.push(e);
        }
        self.cycle += 1;
    }

    fn run_until(&mut self, max_cycles: usize, mut done: impl FnMut(&Self) -> bool) -> usize {
        for n in 0..max_cycles {
            if done(self) {
                return n;
            }
            self.step();
        }
        panic!(
            "condition not reached in {max_cycles} cycles; events: {:?}",
            self.events
        );
    }

    fn bring_up_and_enable(&mut self) {
        self.master.start(self.now()).expect("start");
        self.run_until(3000, |r| r.master.all_operational());
        self.master.enable_all();
        self.run_until(500, |r| r.master.all_enabled());
    }
}

#[test]
fn master_enables_all_drives_and_commands_them_in_cyclic_synchronous_position() {
    let mut r = rig(Vec::new());
    r.bring_up_and_enable();
    let rounds_at_enable = r.emu.counters().rounds;
    assert!(
        rounds_at_enable > 0,
        "the physics runs once nodes are operational"
    );
    let q_enabled = r.emu.truth().q;
    // a sine on every joint: 0.02 rad amplitude at 1 Hz (the pads stay clear of the box)
    let q0: Vec<f64> = (0..NJ)
        .map(|j| r.master.position_rad(j).expect("position"))
        .collect();
    for (j, q) in q0.iter().enumerate() {
        assert!(
            (q - q_enabled[j]).abs() < 1e-4,
            "joint {j}: master reads {q}, truth {}",
            q_enabled[j]
        );
    }
    let mut track = Vec::new();
    for c in 0..1000 {
        let t = c as f64 * 1e-3;
        for (j, q) in q0.iter().enumerate() {
            r.master
                .set_target_rad(j, q + 0.02 * (2.0 * std::f64::consts::PI * t).sin())
                .expect("target");
        }
        r.step();
        let truth = r.emu.truth().clone();
        for j in 0..NJ {
            // the master reads the position the physics reached this cycle (one encoder count)
            let read = r.master.position_rad(j).expect("position");
            let count = 2.0 * std::f64::consts::PI / (131_072.0 * 100.0);
            assert!(
                (read - truth.q[j]).abs() <= count,
                "joint {j}: read {read}, truth {}",
                truth.q[j]
            );
            // the current it reads is the servo's torque (quantization 1 ‰, noise 2 ‰)
            let tau = r.master.torque_nm(j).expect("torque");
            let d = *r.emu.world().drive(j).expect("drive");
            let lsb = d.rated_current * 1e-3 * d.torque_per_amp();
            assert!(
                (tau - truth.motor_torque[j]).abs() < 13.0 * lsb,
                "joint {j}: {tau} vs {}",
                truth.motor_torque[j]
            );
        }
        if c > 200 {
            let target: f64 = q0[3] + 0.02 * (2.0 * std::f64::consts::PI * t).sin();
            track.push(truth.q[3] - target);
        }
    }
    assert!(r.master.all_enabled(), "events: {:?}", r.events);
    for b in r.master.buses() {
        for d in 0..b.drive_count() {
            assert_eq!(
                b.missed_feedback(d),
                0,
                "{} drive {d} missed feedback",
                b.name()
            );
        }
    }
    assert!(
        r.emu.truth().active_points.iter().all(|&n| n == 0),
        "the pads touched the box"
    );
    // the position servo follows the 1 Hz sine: a constant sag under gravity (finite stiffness) plus a
    // small dynamic error (two cycles of CSP pipeline delay, the servo's own lag)
    let sag = track.iter().sum::<f64>() / track.len() as f64;
    let dynamic = track.iter().map(|e| (e - sag).abs()).fold(0.0, f64::max);
    eprintln!("left_j4: sag {sag} rad, dynamic error {dynamic} rad");
    assert!(sag.abs() < 0.02, "left_j4 sags {sag} rad");
    assert!(
        dynamic < 1.5e-3,
        "left_j4 dynamic tracking error {dynamic} rad"
    );
    // lockstep: one physics cycle per SYNC round
    assert_eq!(r.emu.counters().rounds - rounds_at_enable, 1000);
    // both F/T sensors deliver samples the driver accepts, equal to the truth plus the bias
    for (s, d) in r.fts.iter_mut().enumerate() {
        let reading = *d.finish_cycle(&nalgebra::Rotation3::identity());
        assert!(reading.counter.is_some(), "sensor {s} delivered nothing");
        let truth = r.emu.truth().sensor_wrench[s];
        let bias = r.emu.world().params().ft[s].bias;
        for ch in 0..6 {
            let err = reading.raw[ch] - truth[ch] - bias[ch];
            let tol = if ch < 3 { 0.02 } else { 0.5 };
            assert!(
                err.abs() < tol,
                "sensor {s} channel {ch}: raw {} truth {} bias {}",
                reading.raw[ch],
                truth[ch],
                bias[ch]
            );
        }
    }
}

/// Runs a fixed command script; `extra_polls` extra emulator polls per cycle model a different
/// scheduling (a faster or slower machine).
fn scripted_run(extra_polls: usize) -> Vec<f64> {
    let mut r = rig(Vec::new());
    r.bring_up_and_enable();
    let q0: Vec<f64> = (0..NJ)
        .map(|j| r.master.position_rad(j).expect("position"))
        .collect();
    let mut trace = Vec::new();
    for c in 0..300 {
        for (j, q) in q0.iter().enumerate() {
            r.master
                .set_target_rad(j, q + 1e-4 * c as f64)
                .expect("target");
        }
        for _ in 0..extra_polls {
            let now = r.now();
            r.emu.poll(now);
        }
        r.step();
        trace.extend(r.emu.truth().q.iter());
        trace.push(r.emu.truth().box_pose.translation.z);
    }
    trace
}

#[test]
fn lockstep_results_do_not_depend_on_how_often_the_emulator_is_polled() {
    let a = scripted_run(0);
    let b = scripted_run(5);
    assert_eq!(a.len(), b.len());
    assert!(a.iter().zip(&b).all(|(x, y)| x == y), "traces differ");
}

#[test]
fn heartbeat_stop_is_seen_by_the_master_as_lost_node() {
    let mut r = rig(vec![Fault::HeartbeatStop {
        node: 13,
        at: 0.2,
        until: f64::INFINITY,
    }]);
    r.bring_up_and_enable();
    let t_on = r.emu.world().time();
    r.run_until(1000, |r| {
        r.events.iter().any(|(_, e)| {
            matches!(e, MasterEvent::Node(NodeEvent::HeartbeatLost { node, .. }) if node.raw() == 13)
        })
    });
    // the fault starts at 0.2 s of simulated time; the master's consumer timeout is 150 ms
    assert!(r.emu.world().time() >= 0.2_f64.max(t_on));
    assert!(r.emu.counters().heartbeats_suppressed > 0);
    // the other nodes are still fine
    assert!(!r.events.iter().any(|(_, e)| {
        matches!(e, MasterEvent::Node(NodeEvent::HeartbeatLost { node, .. }) if node.raw() != 13)
    }));
}

#[test]
fn drive_fault_sends_emcy_and_the_master_sees_the_fault_then_recovers() {
    let mut r = rig(vec![Fault::DriveFault {
        node: 4,
        code: 0x2310,
        at: 0.3,
        clears: 0.5,
    }]);
    r.bring_up_and_enable();
    r.run_until(2000, |r| r.events.iter().any(|(_, e)| matches!(e, MasterEvent::Emcy(m) if m.error_code == 0x2310 && m.node.raw() == 4)));
    r.run_until(100, |r| !r.master.drive(3).expect("drive").is_enabled());
    assert!(!r.emu.drive(3).expect("drive").operation_enabled());
    // after the cause clears, enabling again resets the fault
    r.run_until(1000, |r| r.emu.world().time() > 0.5);
    r.master.enable_all();
    r.run_until(500, |r| r.master.all_enabled());
}

#[test]
fn stale_and_saturated_ft_sensor_are_reported_by_the_driver() {
    let mut r = rig(vec![
        Fault::FtStale {
            sensor: 0,
            at: 0.1,
            until: f64::INFINITY,
        },
        Fault::FtSaturate {
            sensor: 1,
            force: 5000.0,
            at: 0.1,
            until: f64::INFINITY,
        },
    ]);
    r.bring_up_and_enable();
    r.run_until(2000, |r| r.emu.world().time() > 0.1);
    let mut stale = false;
    let mut saturated = false;
    for _ in 0..10 {
        r.step();
        let c0 = r.fts[0]
            .finish_cycle(&nalgebra::Rotation3::identity())
            .conditions;
        stale |= c0.iter().any(|c| matches!(c, Condition::Stale { .. }));
        let c1 = r.fts[1]
            .finish_cycle(&nalgebra::Rotation3::identity())
            .conditions;
        saturated |= c1.iter().any(|c| matches!(c, Condition::Saturated { .. }));
    }
    assert!(stale, "frozen sensor not reported stale");
    assert!(saturated, "saturated sensor not reported");
}

#[test]
fn dropped_frames_are_counted_and_cost_the_master_feedback() {
    let mut r = rig(vec![Fault::DropFrames {
        bus: 2,
        probability: 0.5,
        at: 0.2,
        until: 0.4,
    }]);
    r.bring_up_and_enable();
    r.run_until(2000, |r| r.emu.world().time() > 0.45);
    assert!(
        r.emu.counters().dropped > 10,
        "dropped {}",
        r.emu.counters().dropped
    );
    let missed = r.master.buses()[2].missed_feedback(0) + r.master.buses()[2].missed_feedback(1);
    assert!(missed > 0, "no TPDO was missed on can2");
    assert_eq!(
        r.master.buses()[0].missed_feedback(0),
        0,
        "can0 is not affected"
    );
}

#[test]
fn emulator_runs_in_its_own_thread() {
    use can_protocol::{Clock, ManualClock};
    use std::sync::Arc;
    let r = rig(Vec::new());
    let clock = Arc::new(ManualClock::new(Instant::ZERO));
    let Rig {
        emu,
        mut master,
        _buses,
        ..
    } = r;
    let handle = emu.spawn(clock.clone(), Duration::from_micros(50));
    master.start(clock.now()).expect("start");
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let mut enable_sent = false;
    while std::time::Instant::now() < deadline && !master.all_enabled() {
        master.sync(clock.now()).expect("sync");
        // the emulator thread answers the SYNC on its own
        std::thread::sleep(Duration::from_micros(300));
        master
            .receive(clock.now(), &mut |_, _| {})
            .expect("receive");
        master.transmit(clock.now()).expect("transmit");
        if master.all_operational() && !enable_sent {
            master.enable_all();
            enable_sent = true;
        }
        clock.advance(Duration::from_millis(1));
    }
    assert!(master.all_enabled(), "not enabled within the deadline");
    let truth = handle.truth().expect("truth");
    assert!(truth.cycle > 0, "the emulator thread stepped the physics");
    let emu = handle.stop().expect("thread result");
    assert!(emu.counters().rounds >= truth.cycle);
    drop(_buses);
}

#[test]
fn corrupted_frames_reach_the_master_with_flipped_bits() {
    let mut r = rig(vec![Fault::CorruptFrames {
        bus: 0,
        probability: 1.0,
        at: 0.3,
        until: 0.32,
    }]);
    r.bring_up_and_enable();
    r.run_until(2000, |r| r.emu.world().time() >= 0.29);
    let count = 2.0 * std::f64::consts::PI / (131_072.0 * 100.0);
    let mut wrong = 0;
    for _ in 0..40 {
        r.step();
        let t = r.emu.truth().q;
        let read = r.master.position_rad(0).expect("position");
        if (read - t[0]).abs() > count {
            wrong += 1;
        }
    }
    assert!(r.emu.counters().corrupted > 0, "nothing corrupted");
    assert!(wrong > 0, "no corrupted position reached the master");
    // can1 was never touched, and after the window can0 is clean again
    let t = r.emu.truth().q;
    assert!((r.master.position_rad(2).expect("position") - t[2]).abs() <= count);
    assert!((r.master.position_rad(0).expect("position") - t[0]).abs() <= count);
}

/// Expedited SDO transfer to `node` on `port` (raw frames, no master): returns the server's reply
/// payload (the 8 data bytes of 0x580 + node).
fn sdo_raw(
    emu: &mut Emulator<MemoryPort>,
    port: &mut MemoryPort,
    node: u8,
    req: [u8; 8],
) -> [u8; 8] {
    use can_protocol::{CanBus, Frame, Received};
    let f = Frame::new(
        can_protocol::CanId::new(0x600 + u16::from(node)).expect("id"),
        &req,
    )
    .expect("frame");
    port.send(&f).expect("send");
    emu.poll(Instant::from_millis(1));
    while let Some(r) = port.recv(Duration::ZERO).expect("recv") {
        if let Received::Frame(f) = r
            && f.id().raw() == 0x580 + u16::from(node)
        {
            let mut out = [0u8; 8];
            out.copy_from_slice(f.data());
            return out;
        }
    }
    panic!("no SDO reply from node {node}");
}

/// Read by a third-party master before any SYNC (issue 22): 0x6064 is the joint's position, not
/// 0 (a master that sets target = actual by SDO before enabling would otherwise command the whole
/// joint position as a jump); 0x6060 takes CSP only (0x6502 lists only it) and aborts profile
/// position with 0x06090030; the emulated F/T sensor aborts a bias command outside its profile's
/// range as the documented device does.
#[test]
fn a_drive_answers_sdo_before_the_first_sync_with_its_position_and_only_its_supported_mode() {
    let (mut emu, buses, topo) = emulator(EmulatorConfig::default());
    let j = 1; // left_j2: a joint far from 0 rad
    let p = topo.joint(j).expect("placement");
    let mut port = buses[p.bus].attach();
    emu.poll(Instant::from_millis(0)); // boot-up, no SYNC
    let q = emu.truth().q[j];
    let want = emu
        .joint_units(j)
        .expect("units")
        .rad_to_counts("left_j2", q)
        .expect("counts");
    assert_ne!(want, 0, "the test joint is away from zero");
    let r = sdo_raw(
        &mut emu,
        &mut port,
        p.node,
        [0x40, 0x64, 0x60, 0, 0, 0, 0, 0],
    );
    assert_eq!(r[0], 0x43, "expedited 4-byte upload: {r:02x?}");
    let got = i32::from_le_bytes([r[4], r[5], r[6], r[7]]);
    assert_eq!(got, want, "0x6064 before the first SYNC: q = {q} rad");
    // 0x6060 = 1 (profile position): aborted, invalid value.
    let r = sdo_raw(
        &mut emu,
        &mut port,
        p.node,
        [0x2F, 0x60, 0x60, 0, 1, 0, 0, 0],
    );
    assert_eq!(r[0], 0x80, "abort: {r:02x?}");
    assert_eq!(u32::from_le_bytes([r[4], r[5], r[6], r[7]]), 0x0609_0030);
    // 0x6060 = 8 (CSP): accepted, and shown in 0x6061.
    let r = sdo_raw(
        &mut emu,
        &mut port,
        p.node,
        [0x2F, 0x60, 0x60, 0, 8, 0, 0, 0],
    );
    assert_eq!(r[0], 0x60, "download confirmed: {r:02x?}");
    let r = sdo_raw(
        &mut emu,
        &mut port,
        p.node,
        [0x40, 0x61, 0x60, 0, 0, 0, 0, 0],
    );
    assert_eq!((r[0], r[4]), (0x4F, 8), "0x6061: {r:02x?}");
    // The left F/T sensor: bias command 7 is outside tare (1) / clear (2).
    let f = topo.force_torque(0).expect("placement");
    let mut ft_port = buses[f.bus].attach();
    let r = sdo_raw(
        &mut emu,
        &mut ft_port,
        f.node,
        [0x2F, 0x20, 0x20, 0, 7, 0, 0, 0],
    );
    assert_eq!(r[0], 0x80, "abort: {r:02x?}");
    assert_eq!(u32::from_le_bytes([r[4], r[5], r[6], r[7]]), 0x0609_0031);
}

/// A third-party master bringing a drive up by SDO in Pre-operational (issue 22): the statusword
/// is Switch on disabled from boot-up on (transition 1 needs no SYNC), each controlword written by
/// SDO takes effect on receipt, and no SYNC round runs meanwhile (no node is Operational).
#[test]
fn a_drive_runs_its_state_machine_on_sdo_controlwords_before_any_sync() {
    let (mut emu, buses, topo) = emulator(EmulatorConfig::default());
    let p = topo.joint(3).expect("placement");
    let mut port = buses[p.bus].attach();
    emu.poll(Instant::from_millis(0)); // boot-up, no SYNC
    let read = [0x40, 0x41, 0x60, 0, 0, 0, 0, 0];
    let r = sdo_raw(&mut emu, &mut port, p.node, read);
    assert_eq!(r[0], 0x4B, "expedited 2-byte upload: {r:02x?}");
    assert_eq!(
        u16::from_le_bytes([r[4], r[5]]),
        0x0240,
        "Switch on disabled at boot-up"
    );
    for (cw, want) in [(0x06u8, 0x0231u16), (0x07, 0x0233), (0x0F, 0x1237)] {
        let r = sdo_raw(
            &mut emu,
            &mut port,
            p.node,
            [0x2B, 0x40, 0x60, 0, cw, 0, 0, 0],
        );
        assert_eq!(r[0], 0x60, "download confirmed: {r:02x?}");
        let r = sdo_raw(&mut emu, &mut port, p.node, read);
        assert_eq!(
            u16::from_le_bytes([r[4], r[5]]),
            want,
            "0x6041 after 0x6040 = {cw:#04x}"
        );
    }
    assert_eq!(emu.counters().rounds, 0, "no SYNC round ran");
}
