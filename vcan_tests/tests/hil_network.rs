//! HIL: the project's default CAN topology (docs/CONVENTIONS.md: 14 CiA 402 drives and two F/T
//! sensor nodes on eight buses) brought up by `can_protocol`'s master over real SocketCAN, with
//! `can_protocol`'s device side (one socket per device) in its own thread: boot-up, SDO set-up,
//! NMT start, CiA 402 enable, cyclic synchronous position exchange. Bus `canN` runs on `vcanN`.
//!
//! Speed independence: the master's timeouts are set far beyond anything a slow guest needs, and
//! each cycle waits (with a failure deadline) until every drive's and sensor's PDOs of that SYNC
//! arrived, instead of assuming they arrive within 1 ms. Run with `scripts/hil.sh`.

use can_protocol::bus::SocketCanConfig;
use can_protocol::cia402::{DriveDevice, DriveState, JointUnits};
use can_protocol::device::{Device, DeviceConfig, DeviceEvent};
use can_protocol::master::{BusMaster, DriveSpec, Master, MasterConfig, MasterEvent, NodeSpec};
use can_protocol::node::tpdo_id;
use can_protocol::od::{Entry, Value};
use can_protocol::pdo::{MappedObject, PdoConfig, PdoDirection, PdoMapping, PdoType};
use can_protocol::sdo::SdoOp;
use can_protocol::{CanBus, Clock, MonotonicClock, NodeId, Received, SocketCanBus};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// (joint, node, bus) per docs/CONVENTIONS.md.
const JOINTS: [(&str, u8, usize); 14] = [
    ("left_j1", 1, 0),
    ("left_j2", 2, 0),
    ("left_j3", 3, 1),
    ("left_j4", 4, 1),
    ("left_j5", 5, 2),
    ("left_j6", 6, 2),
    ("left_j7", 7, 3),
    ("right_j1", 11, 4),
    ("right_j2", 12, 4),
    ("right_j3", 13, 5),
    ("right_j4", 14, 5),
    ("right_j5", 15, 6),
    ("right_j6", 16, 6),
    ("right_j7", 17, 7),
];
/// (name, node, bus) of the F/T sensor nodes.
const SENSORS: [(&str, u8, usize); 2] = [("left_ft", 40, 3), ("right_ft", 41, 7)];

/// Failure bound for one phase (bring-up, enable, one cycle): generous for a TCG guest.
const PHASE_DEADLINE: Duration = Duration::from_secs(120);

fn node(raw: u8) -> NodeId {
    NodeId::new(raw).unwrap_or_else(|e| panic!("node id {raw}: {e}"))
}

fn socket_bus(bus: usize) -> SocketCanBus {
    let iface = format!("vcan{bus}");
    SocketCanBus::open(&SocketCanConfig::new(&iface))
        .unwrap_or_else(|e| panic!("SocketCanBus::open({iface}): {e}; run through scripts/hil.sh"))
}

/// A sensor-like node: 8 INT16 objects at 0x2010 sent as two synchronous TPDOs of 4 each.
fn sensor_device(id: NodeId) -> Device {
    let mut d = Device::new(id, DeviceConfig::default());
    for s in 1..=8u8 {
        let v = i16::from(id.raw()) * 100 + i16::from(s);
        d.od_mut()
            .insert(0x2010, s, Entry::ro(Value::I16(v)).mappable());
    }
    d.mark_defaults();
    d
}

/// The master's SDO set-up of a sensor node: TPDO1 = 0x2010:1..4, TPDO2 = 0x2010:5..8, every SYNC.
fn sensor_setup(id: NodeId) -> Vec<SdoOp> {
    let mut ops = Vec::new();
    for (number, first) in [(1u16, 1u8), (2, 5)] {
        let objs: Vec<MappedObject> = (first..first + 4)
            .map(|s| MappedObject::new(0x2010, s, PdoType::I16))
            .collect();
        let cfg = PdoConfig {
            number,
            direction: PdoDirection::Tpdo,
            cob_id: tpdo_id(number as u8, id),
            transmission_type: 1,
            mapping: PdoMapping::new(&objs).expect("4 × 16 bits fit a PDO"),
        };
        ops.extend(cfg.setup_sequence());
    }
    ops
}

enum Dev {
    Drive(DriveDevice),
    Sensor(Device),
}

/// One device with its own socket on its bus.
struct Endpoint {
    bus: SocketCanBus,
    dev: Dev,
}

impl Endpoint {
    /// Handles everything pending; returns whether anything happened.
    fn pump(&mut self, now: can_protocol::Instant) -> bool {
        let mut busy = false;
        while let Some(r) = self.bus.try_recv().expect("device recv") {
            busy = true;
            let Received::Frame(f) = r else { continue };
            match &mut self.dev {
                Dev::Drive(d) => {
                    if d.on_frame(&f, now) == Some(DeviceEvent::Sync) {
                        // An ideal servo: the position follows the target while enabled.
                        if d.operation_enabled() {
                            d.set_position_actual(d.target_position());
                            d.set_current_actual(100);
                        }
                        d.process_sync();
                    }
                }
                Dev::Sensor(s) => {
                    if s.on_frame(&f, now) == Some(DeviceEvent::Sync) {
                        s.process_sync();
                    }
                }
            }
        }
        match &mut self.dev {
            Dev::Drive(d) => d.poll(now),
            Dev::Sensor(s) => s.poll(now),
        }
        loop {
            let f = match &mut self.dev {
                Dev::Drive(d) => d.poll_transmit(),
                Dev::Sensor(s) => s.poll_transmit(),
            };
            let Some(f) = f else { break };
            self.bus.send(&f).expect("device send");
            busy = true;
        }
        busy
    }
}

/// Runs every device until `stop`, then returns the drives' final states in joint order.
fn run_devices(stop: Arc<AtomicBool>) -> std::thread::JoinHandle<Vec<DriveState>> {
    let mut endpoints = Vec::new();
    for (_, id, bus) in JOINTS {
        let mut d = DriveDevice::new(node(id), DeviceConfig::default(), 5000);
        // Each drive starts at a different position.
        d.set_position_actual(i32::from(id) * 10_000);
        endpoints.push(Endpoint {
            bus: socket_bus(bus),
            dev: Dev::Drive(d),
        });
    }
    for (_, id, bus) in SENSORS {
        endpoints.push(Endpoint {
            bus: socket_bus(bus),
            dev: Dev::Sensor(sensor_device(node(id))),
        });
    }
    std::thread::spawn(move || {
        let clock = MonotonicClock::new();
        for e in &mut endpoints {
            match &mut e.dev {
                Dev::Drive(d) => d.start(clock.now()),
                Dev::Sensor(s) => s.start(clock.now()),
            }
        }
        while !stop.load(Ordering::Relaxed) {
            let now = clock.now();
            let mut busy = false;
            for e in &mut endpoints {
                busy |= e.pump(now);
            }
            if !busy {
                std::thread::sleep(Duration::from_micros(200));
            }
        }
        endpoints
            .iter()
            .filter_map(|e| match &e.dev {
                Dev::Drive(d) => Some(d.drive().state()),
                Dev::Sensor(_) => None,
            })
            .collect()
    })
}

/// Timeouts no slow machine reaches: the test must not depend on speed.
fn patient_config() -> MasterConfig {
    MasterConfig {
        heartbeat_timeout: Duration::from_secs(60),
        sdo_timeout: Duration::from_secs(20),
        boot_timeout: Duration::from_secs(90),
        enable_timeout: Duration::from_secs(60),
        ..MasterConfig::default()
    }
}

struct Network {
    master: Master<SocketCanBus>,
    clock: MonotonicClock,
    /// (bus, COB-ID, data) of the sensor PDOs received in the current cycle.
    sensor_pdos: Vec<(usize, u16, Vec<u8>)>,
}

impl Network {
    fn new() -> Self {
        let mut master = Master::new();
        for bus in 0..8 {
            master.add_bus(BusMaster::new(socket_bus(bus), patient_config()));
        }
        for (joint, id, bus) in JOINTS {
            master
                .add_drive(
                    bus,
                    DriveSpec {
                        joint: joint.into(),
                        node: node(id),
                        units: JointUnits::default(),
                    },
                )
                .unwrap_or_else(|e| panic!("add drive {joint}: {e}"));
        }
        for (name, id, bus) in SENSORS {
            master.buses_mut()[bus]
                .add_node(NodeSpec {
                    name: name.into(),
                    node: node(id),
                    setup: sensor_setup(node(id)),
                })
                .unwrap_or_else(|e| panic!("add node {name}: {e}"));
        }
        Self {
            master,
            clock: MonotonicClock::new(),
            sensor_pdos: Vec::new(),
        }
    }

    fn receive(&mut self) {
        let now = self.clock.now();
        let pdos = &mut self.sensor_pdos;
        self.master
            .receive(now, &mut |bus, f| {
                pdos.push((bus, f.id().raw(), f.data().to_vec()))
            })
            .expect("master receive");
    }

    /// One cycle: SYNC on all eight buses, wait until every drive's TPDO and both sensors' two
    /// TPDOs of this SYNC arrived, then run the drive state machines and send the RPDOs.
    fn cycle(&mut self) {
        let start = Instant::now();
        let mut synced = [false; 8];
        while !synced.iter().all(|&s| s) {
            assert!(
                start.elapsed() < PHASE_DEADLINE,
                "SYNC not due within {PHASE_DEADLINE:?}"
            );
            let now = self.clock.now();
            for (b, done) in synced.iter_mut().enumerate() {
                if !*done {
                    *done = self.master.buses_mut()[b].sync(now).expect("SYNC");
                }
            }
            if !synced.iter().all(|&s| s) {
                std::thread::sleep(Duration::from_micros(100));
            }
        }
        self.sensor_pdos.clear();
        loop {
            self.receive();
            let drives_fresh =
                (0..JOINTS.len()).all(|j| self.master.feedback(j).is_some_and(|f| f.1));
            let sensors_in = [(3, 0x1A8), (3, 0x2A8), (7, 0x1A9), (7, 0x2A9)]
                .iter()
                .all(|&(b, id)| self.sensor_pdos.iter().any(|p| p.0 == b && p.1 == id));
            if drives_fresh && sensors_in {
                break;
            }
            assert!(
                start.elapsed() < PHASE_DEADLINE,
                "cycle's PDOs incomplete after {PHASE_DEADLINE:?}: sensor PDOs {:?}",
                self.sensor_pdos
            );
            std::thread::sleep(Duration::from_micros(100));
        }
        self.master
            .transmit(self.clock.now())
            .expect("master transmit");
    }

    fn events(&mut self) -> Vec<(usize, MasterEvent)> {
        std::iter::from_fn(|| self.master.next_event()).collect()
    }
}

#[test]
fn default_topology_of_fourteen_drives_and_two_sensors_runs_cyclic_position_over_eight_vcan_buses()
{
    let stop = Arc::new(AtomicBool::new(false));
    let mut net = Network::new();
    let devices = run_devices(Arc::clone(&stop));
    // Stop the device thread even when an assertion fails.
    struct StopOnDrop(Arc<AtomicBool>);
    impl Drop for StopOnDrop {
        fn drop(&mut self) {
            self.0.store(true, Ordering::Relaxed);
        }
    }
    let _stop_guard = StopOnDrop(Arc::clone(&stop));

    // Bring-up: reset communication, boot-up, SDO set-up of every node, NMT start, operational
    // heartbeats. Before all are operational no drive sends PDOs, so this phase only polls.
    net.master.start(net.clock.now()).expect("master start");
    let start = Instant::now();
    while !net.master.all_operational() {
        assert!(
            start.elapsed() < PHASE_DEADLINE,
            "not all nodes operational within {PHASE_DEADLINE:?}: {:?}",
            net.events()
        );
        let now = net.clock.now();
        net.master.sync(now).expect("SYNC");
        net.receive();
        net.master.transmit(net.clock.now()).expect("transmit");
        std::thread::sleep(Duration::from_micros(500));
    }
    let errors: Vec<_> = net
        .events()
        .into_iter()
        .filter(|(_, e)| matches!(e, MasterEvent::Error(_) | MasterEvent::Bus { .. }))
        .collect();
    assert!(
        errors.is_empty(),
        "bring-up errors or bus events: {errors:?}"
    );

    // Feedback misses so far are the bring-up loop's, which does not wait for PDOs.
    let missed_before: Vec<Vec<u64>> = net
        .master
        .buses()
        .iter()
        .map(|b| (0..b.drive_count()).map(|i| b.missed_feedback(i)).collect())
        .collect();

    // CiA 402 enable of all 14 drives, cycle by cycle.
    net.master.enable_all();
    let mut cycles = 0;
    while !net.master.all_enabled() {
        net.cycle();
        cycles += 1;
        assert!(
            cycles < 100,
            "drives not enabled after 100 cycles: {:?}",
            net.events()
        );
    }
    // Enabling did not move any joint: each target is still its start position.
    let q0: Vec<f64> = (0..JOINTS.len())
        .map(|j| net.master.position_rad(j).expect("position"))
        .collect();
    let units = JointUnits::default();
    let rad_per_count =
        std::f64::consts::TAU / (f64::from(units.counts_per_rev) * units.gear_ratio);
    for (j, (joint, id, _)) in JOINTS.iter().enumerate() {
        let expected = f64::from(i32::from(*id) * 10_000) * rad_per_count;
        assert!(
            (q0[j] - expected).abs() < 1e-9,
            "{joint} (node {id}) at {} rad after enable, started at {expected} rad",
            q0[j]
        );
    }

    // A ramp of 1e-4 rad per cycle on every joint for 50 cycles.
    for k in 1..=50 {
        for (j, q) in q0.iter().enumerate() {
            net.master
                .set_target_rad(j, q + 1e-4 * f64::from(k))
                .expect("set target");
        }
        net.cycle();
    }
    for (j, (joint, _, _)) in JOINTS.iter().enumerate() {
        let (fb, fresh) = net.master.feedback(j).expect("feedback");
        assert!(fresh, "{joint}: feedback stale");
        let q = net.master.drive(j).expect("drive").position_rad(&fb);
        // The RPDO sent in cycle n takes effect at SYNC n+1 (CiA 301: synchronous RPDOs act at
        // the next SYNC); the ideal servo is there at SYNC n+2, whose TPDO reports it. So after
        // cycle 50 the feedback is exactly the command of cycle 48.
        let expected = q0[j] + 1e-4 * 48.0;
        assert!(
            (q - expected).abs() < 0.5 * rad_per_count + 1e-9,
            "{joint}: at {q} rad, commanded {expected} rad in cycle 48"
        );
        // 100 ‰ of 5 A = 0.5 A → 0.5 A · 0.1 N·m/A · 100 · 0.8 = 4 N·m at the joint.
        let tau = net.master.torque_nm(j).expect("torque");
        assert!((tau - 4.0).abs() < 1e-9, "{joint}: {tau} N·m");
    }
    // The sensors' TPDO1 carries 0x2010:1..4 as configured over SDO: node·100 + subindex.
    let left = net
        .sensor_pdos
        .iter()
        .find(|p| p.1 == 0x1A8)
        .expect("left sensor TPDO1");
    let want: Vec<u8> = (1..=4i16).flat_map(|s| (4000 + s).to_le_bytes()).collect();
    assert_eq!(left.2, want, "left sensor TPDO1 payload");
    let right = net
        .sensor_pdos
        .iter()
        .find(|p| p.1 == 0x2A9)
        .expect("right sensor TPDO2");
    let want: Vec<u8> = (5..=8i16).flat_map(|s| (4100 + s).to_le_bytes()).collect();
    assert_eq!(right.2, want, "right sensor TPDO2 payload");

    for (bus, b) in net.master.buses().iter().enumerate() {
        // The devices booted before the master's NMT reset communication, so each node boots
        // twice: a response to an SDO request sent after the first boot-up can arrive after the
        // second one restarted the set-up, and is dropped as unexpected. At most one a node;
        // nothing else may be unusable.
        let mut c = b.counters();
        let nodes_on_bus = b.node_names().count() as u64;
        assert!(
            c.unexpected_sdo <= nodes_on_bus,
            "{}: {} stale SDO responses for {nodes_on_bus} nodes",
            b.name(),
            c.unexpected_sdo
        );
        c.unexpected_sdo = 0;
        assert_eq!(c.total(), 0, "{}: unusable frames {c:?}", b.name());
        for (i, before) in missed_before[bus].iter().enumerate() {
            assert_eq!(
                b.missed_feedback(i),
                *before,
                "{}: drive {i} missed feedback in a waited cycle",
                b.name()
            );
        }
    }
    let problems: Vec<_> = net
        .events()
        .into_iter()
        .filter(|(_, e)| matches!(e, MasterEvent::Error(_) | MasterEvent::Bus { .. }))
        .collect();
    assert!(
        problems.is_empty(),
        "errors or bus events while cycling: {problems:?}"
    );

    stop.store(true, Ordering::Relaxed);
    let drives = devices.join().expect("device thread");
    assert_eq!(drives.len(), JOINTS.len());
    for ((joint, _, _), state) in JOINTS.iter().zip(&drives) {
        assert_eq!(
            *state,
            DriveState::OperationEnabled,
            "{joint} on the device side"
        );
    }
}
