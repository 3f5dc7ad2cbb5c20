//! Losing the master (issue 15 item 4), protocol level: the master's own heartbeat on the wire,
//! the drives' set-up writes 0x1016 / 0x6007 / 0x605A, the emulated drive's consumer and its
//! reaction, and a fresh master adopting the drives that reacted. One memory bus, simulated time.

use can_protocol::cia402::{DriveDevice, DriveState, JointUnits, obj};
use can_protocol::device::{DeviceConfig, DeviceEvent};
use can_protocol::master::{BusMaster, DriveSpec, MasterConfig, MasterHeartbeat};
use can_protocol::nmt::{NmtCommand, nmt_frame};
use can_protocol::sdo::{SdoOp, SdoSequence, SequenceStatus};
use can_protocol::{
    AbortCode, CanBus, Error, Frame, Instant, MemoryBus, MemoryPort, NodeId, SdoClient,
};
use std::time::Duration;

fn n(x: u8) -> NodeId {
    NodeId::new(x).unwrap()
}

const MASTER: u8 = 127;
const PERIOD_MS: u64 = 20;
const CONSUMER_MS: u64 = 100;

fn heartbeat_config() -> MasterConfig {
    MasterConfig {
        master_heartbeat: Some(MasterHeartbeat {
            node: n(MASTER),
            period: Duration::from_millis(PERIOD_MS),
            consumer_time: Duration::from_millis(CONSUMER_MS),
            abort_connection_option: 3,
            quick_stop_option: 6,
        }),
        ..MasterConfig::default()
    }
}

struct Drive {
    port: MemoryPort,
    dev: DriveDevice,
}

impl Drive {
    /// Frames in, SYNC processing with an ideal servo (actual = demand = target while enabled;
    /// in Quick stop active both stay), poll,
    /// frames out.
    fn pump(&mut self, now: Instant) {
        while let Some(r) = self.port.try_recv().unwrap() {
            let Some(f) = r.frame() else { continue };
            if self.dev.on_frame(&f, now) == Some(DeviceEvent::Sync) {
                if self.dev.operation_enabled() {
                    let t = self.dev.target_position();
                    self.dev.set_position_actual(t);
                    self.dev.set_position_demand(t);
                }
                self.dev.process_sync();
            }
        }
        self.dev.poll(now);
        while let Some(f) = self.dev.poll_transmit() {
            self.port.send(&f).unwrap();
        }
    }
}

struct Rig {
    bus: MemoryBus,
    drives: Vec<Drive>,
    /// Everything on the wire, with the time it was read.
    spy: MemoryPort,
    wire: Vec<(Instant, Frame)>,
    t: Instant,
}

impl Rig {
    fn new() -> Rig {
        let bus = MemoryBus::new("can0");
        let drives = [1u8, 2]
            .into_iter()
            .map(|node| {
                let mut dev = DriveDevice::new(n(node), DeviceConfig::default(), 5000);
                dev.set_position_actual(i32::from(node) * 50_000);
                Drive {
                    port: bus.attach(),
                    dev,
                }
            })
            .collect();
        let spy = bus.attach();
        let mut r = Rig {
            bus,
            drives,
            spy,
            wire: Vec::new(),
            t: Instant::ZERO,
        };
        for d in &mut r.drives {
            d.dev.start(r.t);
        }
        r
    }

    fn master(&self) -> BusMaster<MemoryPort> {
        let mut m = BusMaster::new(self.bus.attach(), heartbeat_config());
        for node in [1u8, 2] {
            m.add_drive(DriveSpec {
                joint: format!("left_j{node}"),
                node: n(node),
                units: JointUnits::default(),
            })
            .unwrap();
        }
        m
    }

    fn devices(&mut self) {
        for d in &mut self.drives {
            d.pump(self.t);
        }
        while let Some(r) = self.spy.try_recv().unwrap() {
            if let Some(f) = r.frame() {
                self.wire.push((self.t, f));
            }
        }
    }

    /// One 1 ms cycle of master `m` (SYNC, devices, receive, transmit, devices, receive).
    fn cycle(&mut self, m: &mut BusMaster<MemoryPort>) {
        m.sync(self.t).unwrap();
        self.devices();
        m.receive(self.t, &mut |_| {}).unwrap();
        m.transmit(self.t).unwrap();
        self.devices();
        m.receive(self.t, &mut |_| {}).unwrap();
        self.t = self.t + Duration::from_millis(1);
    }

    /// 1 ms with no master at all (the devices keep their clock).
    fn alone(&mut self) {
        self.devices();
        self.t = self.t + Duration::from_millis(1);
    }

    fn bring_up(&mut self, m: &mut BusMaster<MemoryPort>) {
        // As the daemon's start-up: no SYNC until every node is Operational (the heartbeat
        // goes out from `receive`).
        m.start(self.t).unwrap();
        for _ in 0..1000 {
            self.devices();
            m.receive(self.t, &mut |_| {}).unwrap();
            self.t = self.t + Duration::from_millis(1);
            if m.all_operational() {
                break;
            }
        }
        assert!(m.all_operational(), "bring-up");
        m.enable_all();
        for _ in 0..50 {
            self.cycle(m);
        }
        assert!(m.all_enabled(), "enable");
        while let Some(e) = m.next_event() {
            assert!(
                !matches!(e, can_protocol::master::MasterEvent::Error(_)),
                "{e:?}"
            );
        }
    }
}

#[test]
fn the_master_heartbeat_is_0x77f_operational_every_period_and_the_drives_are_told_to_consume_it() {
    let mut rig = Rig::new();
    let mut m = rig.master();
    rig.bring_up(&mut m);
    for d in &rig.drives {
        let od = d.dev.device().od();
        assert_eq!(
            od.get_u32(0x1016, 1),
            Some((127 << 16) | 100),
            "0x1016:01 = master node << 16 | consumer ms"
        );
        assert_eq!(od.get_i16(obj::ABORT_CONNECTION_OPTION, 0), Some(3));
        assert_eq!(od.get_i16(obj::QUICK_STOP_OPTION, 0), Some(6));
        assert!(d.dev.consumer_armed(), "a master heartbeat arrived");
    }
    // The set-up wrote them by SDO (expedited download, 4 / 2 / 2 bytes), before NMT start.
    let writes: Vec<(u16, u8, Vec<u8>)> = rig
        .wire
        .iter()
        .filter(|(_, f)| f.id().raw() == 0x601)
        .filter(|(_, f)| f.data()[0] & 0xE0 == 0x20)
        .map(|(_, f)| {
            let d = f.data();
            let len = 4 - usize::from((d[0] >> 2) & 3);
            (
                u16::from_le_bytes([d[1], d[2]]),
                d[3],
                d[4..4 + len].to_vec(),
            )
        })
        .collect();
    for (index, sub, data) in [
        (
            0x1016u16,
            1u8,
            ((127u32 << 16) | 100).to_le_bytes().to_vec(),
        ),
        (0x6007, 0, 3i16.to_le_bytes().to_vec()),
        (0x605A, 0, 6i16.to_le_bytes().to_vec()),
    ] {
        assert!(
            writes.contains(&(index, sub, data.clone())),
            "{index:04X}:{sub} = {data:02X?} not written: {writes:04X?}"
        );
    }
    // The heartbeat over one second of cycles: COB-ID 0x77F, one byte 0x05, every 20 ms.
    rig.wire.clear();
    for _ in 0..1000 {
        rig.cycle(&mut m);
    }
    let hb: Vec<&(Instant, Frame)> = rig
        .wire
        .iter()
        .filter(|(_, f)| f.id().raw() == 0x77F)
        .collect();
    assert!(
        (49..=51).contains(&hb.len()),
        "{} heartbeats in 1 s",
        hb.len()
    );
    assert!(hb.iter().all(|(_, f)| f.data() == [0x05]));
    for w in hb.windows(2) {
        let gap = w[1].0.saturating_duration_since(w[0].0);
        assert_eq!(gap, Duration::from_millis(PERIOD_MS), "heartbeat gap");
    }
    // With the heartbeat running no drive ever reacted.
    for d in &rig.drives {
        assert_eq!(d.dev.heartbeat_losses(), 0);
        assert_eq!(d.dev.state(), DriveState::OperationEnabled);
    }
    assert!(m.heartbeats_sent() >= hb.len() as u64);
}

#[test]
fn drives_quick_stop_within_the_consumer_time_and_a_new_master_adopts_them_without_a_jump() {
    let mut rig = Rig::new();
    let mut m = rig.master();
    rig.bring_up(&mut m);
    for (k, d) in [10_000i32, -20_000].into_iter().enumerate() {
        let p = rig.drives[k].dev.target_position();
        m.drive_mut(k).unwrap().set_target_counts(p + d);
    }
    for _ in 0..30 {
        rig.cycle(&mut m);
    }
    let held: Vec<i32> = rig.drives.iter().map(|d| d.dev.target_position()).collect();
    // The master dies.
    drop(m);
    let last_hb = rig
        .wire
        .iter()
        .rev()
        .find(|(_, f)| f.id().raw() == 0x77F)
        .map(|(t, _)| *t)
        .expect("a heartbeat before the kill");
    let killed = rig.t;
    let mut reacted = [None; 2];
    for _ in 0..300 {
        rig.devices();
        for (k, d) in rig.drives.iter().enumerate() {
            if reacted[k].is_none() && d.dev.state() != DriveState::OperationEnabled {
                reacted[k] = Some((rig.t, d.dev.state()));
            }
        }
        rig.t = rig.t + Duration::from_millis(1);
    }
    for (k, r) in reacted.iter().enumerate() {
        let (at, state) = r.expect("the drive reacted");
        assert_eq!(state, DriveState::QuickStopActive, "drive {k}");
        let after_hb = at.saturating_duration_since(last_hb);
        assert!(
            after_hb > Duration::from_millis(CONSUMER_MS)
                && after_hb <= Duration::from_millis(CONSUMER_MS + 2),
            "drive {k} reacted {after_hb:?} after the last heartbeat"
        );
        assert!(at.saturating_duration_since(killed) <= Duration::from_millis(CONSUMER_MS + 2));
        let d = &rig.drives[k].dev;
        assert_eq!(d.heartbeat_losses(), 1, "one loss, reported once");
        assert_eq!(d.connection_aborts(), 1);
        assert_eq!(d.drive().holding_commands().torque_off(), 0);
        assert_eq!(d.target_position(), held[k]);
    }
    // Each drive sent EMCY 0x8130 (heartbeat error) once.
    for node in [1u16, 2] {
        let emcy: Vec<&Frame> = rig
            .wire
            .iter()
            .filter(|(t, f)| *t >= killed && f.id().raw() == 0x80 + node)
            .map(|(_, f)| f)
            .collect();
        assert_eq!(emcy.len(), 1, "node {node}");
        assert_eq!(&emcy[0].data()[..2], &0x8130u16.to_le_bytes());
    }
    // A restarted master: probes, adopts in Quick stop active, enables by transition 16.
    let mut m2 = rig.master();
    rig.bring_up(&mut m2);
    for (k, &held) in held.iter().enumerate() {
        let p = m2.drive_probe(k).expect("probed");
        assert!(p.adopted, "drive {k} adopted");
        assert_eq!(p.state(), DriveState::QuickStopActive);
        assert_eq!(p.held(), held);
        assert_eq!(m2.drive(k).unwrap().target_counts(), held, "no jump");
        let d = &rig.drives[k].dev;
        assert_eq!(d.state(), DriveState::OperationEnabled);
        assert_eq!(d.target_position(), held);
        assert_eq!(d.drive().holding_commands().torque_off(), 0);
        assert!(d.consumer_armed(), "the new master's heartbeat re-armed it");
    }
}

/// Runs one SDO op against the first drive (no SYNC), returning the sequence's outcome.
fn sdo(rig: &mut Rig, op: SdoOp) -> SequenceStatus {
    let mut port = rig.bus.attach();
    let node = rig.drives[0].dev.device().node();
    let mut client = SdoClient::new(node, Duration::from_millis(100));
    let mut seq = SdoSequence::new(vec![op]);
    loop {
        let st = seq.step(&mut client, rig.t);
        if st != SequenceStatus::Running {
            return st;
        }
        while let Some(f) = client.poll_transmit() {
            port.send(&f).unwrap();
        }
        rig.devices();
        while let Some(r) = port.try_recv().unwrap() {
            if let Some(f) = r.frame() {
                client.on_frame(&f, rig.t);
            }
        }
        client.poll(rig.t);
        rig.t = rig.t + Duration::from_micros(100);
    }
}

fn aborted(st: &SequenceStatus) -> Option<AbortCode> {
    match st {
        SequenceStatus::Failed(Error::SdoAbort { code, .. }) => Some(*code),
        _ => None,
    }
}

#[test]
fn the_emulated_drive_takes_only_the_supported_codes_and_consumer_entries_by_sdo() {
    let mut rig = Rig::new();
    rig.devices();
    for (index, sub, bad) in [
        (0x6007u16, 0u8, 4i16),
        (0x6007, 0, -1),
        (0x605A, 0, 9),
        (0x605A, 0, -3),
    ] {
        let st = sdo(&mut rig, SdoOp::write_i16(index, sub, bad));
        assert_eq!(
            aborted(&st),
            Some(AbortCode::INVALID_VALUE),
            "{index:04X} = {bad}: {st:?}"
        );
    }
    for (index, good) in [(0x6007u16, 0i16), (0x6007, 3), (0x605A, 0), (0x605A, 8)] {
        assert_eq!(
            sdo(&mut rig, SdoOp::write_i16(index, 0, good)),
            SequenceStatus::Done
        );
        assert_eq!(
            rig.drives[0].dev.device().od().get_i16(index, 0),
            Some(good)
        );
    }
    // 0x1016: sub 0 is the entry count (read-only), sub 1 takes node << 16 | ms with node 1..=127
    // and the reserved bits 24..31 clear; no sub 2.
    assert_eq!(
        aborted(&sdo(&mut rig, SdoOp::write_u8(0x1016, 0, 2))),
        Some(AbortCode::READ_ONLY)
    );
    assert_eq!(
        aborted(&sdo(&mut rig, SdoOp::write_u32(0x1016, 1, 0x0100_0064))),
        Some(AbortCode::VALUE_TOO_HIGH)
    );
    assert_eq!(
        aborted(&sdo(&mut rig, SdoOp::write_u32(0x1016, 1, 0x0080_0064))),
        Some(AbortCode::VALUE_TOO_HIGH)
    );
    assert_eq!(
        aborted(&sdo(&mut rig, SdoOp::write_u32(0x1016, 2, 0x007F_0064))),
        Some(AbortCode::NO_SUBINDEX)
    );
    assert_eq!(
        sdo(&mut rig, SdoOp::write_u32(0x1016, 1, 0x007F_0064)),
        SequenceStatus::Done
    );
    assert_eq!(
        rig.drives[0].dev.heartbeat_consumer(),
        Some((n(127), Duration::from_millis(100)))
    );
    let st = sdo(
        &mut rig,
        SdoOp::Read {
            index: 0x1016,
            sub: 0,
        },
    );
    assert_eq!(st, SequenceStatus::Done);
}

#[test]
fn the_reaction_follows_0x6007_and_a_consumer_is_armed_only_by_its_own_node() {
    for (code, expect) in [
        (0i16, DriveState::OperationEnabled),
        (1, DriveState::Fault),
        (2, DriveState::SwitchOnDisabled),
        (3, DriveState::QuickStopActive),
    ] {
        let mut rig = Rig::new();
        let mut m = rig.master();
        m.set_master_heartbeat(
            Duration::from_millis(PERIOD_MS),
            Duration::from_millis(CONSUMER_MS),
        );
        rig.bring_up(&mut m);
        assert_eq!(
            sdo(&mut rig, SdoOp::write_i16(0x6007, 0, code)),
            SequenceStatus::Done
        );
        for _ in 0..50 {
            rig.cycle(&mut m);
        }
        drop(m);
        // Another node's heartbeat (node 126) does not keep the consumer of node 127 alive.
        let mut other = rig.bus.attach();
        for _ in 0..300 {
            other
                .send(&can_protocol::nmt::heartbeat_frame(
                    n(126),
                    can_protocol::nmt::NmtState::Operational,
                ))
                .unwrap();
            rig.alone();
        }
        let d = &rig.drives[0].dev;
        // A fault signal goes through Fault reaction active to Fault at the next cycle.
        let state = match d.state() {
            DriveState::FaultReactionActive => DriveState::Fault,
            s => s,
        };
        assert_eq!(state, expect, "0x6007 = {code}");
        assert_eq!(d.heartbeat_losses(), 1, "0x6007 = {code}");
    }
    // NMT reset communication restores 0x1016 (consumer off): no reaction afterwards.
    let mut rig = Rig::new();
    let mut m = rig.master();
    rig.bring_up(&mut m);
    drop(m);
    let mut port = rig.bus.attach();
    port.send(&nmt_frame(NmtCommand::ResetCommunication, Some(n(1))))
        .unwrap();
    for _ in 0..300 {
        rig.alone();
    }
    assert_eq!(rig.drives[0].dev.heartbeat_consumer(), None);
    assert_eq!(rig.drives[0].dev.heartbeat_losses(), 0);
    assert_eq!(rig.drives[1].dev.heartbeat_losses(), 1);
}
